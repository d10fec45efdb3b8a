"""Renders: fields and shapes, and each defect kind changing them as the thesis says."""

from __future__ import annotations

import numpy as np
import pytest

import sim

LENS = {"kind": "lens"}  # LB1471 defaults
SMALL = {"spatial": (48, 48), "field_mm": (24, 24), "rays_per_beam": 16, "cache": False}


def _scan(defects=(), pose=None, **kw):
    scene = {"object": LENS, "defects": list(defects)}
    if pose:
        scene["pose"] = pose
    return sim.render_scanner(scene, **{**SMALL, **kw})


@pytest.fixture(scope="module")
def ok():
    return _scan()


def _spread(dm):
    """Angular second moment (bins²) about the mean, per sample."""
    J, K = dm.shape[-2:]
    jj, kk = np.meshgrid(np.arange(J), np.arange(K), indexing="ij")
    p = dm / np.maximum(dm.sum(axis=(-1, -2), keepdims=True), 1e-12)
    mj = (p * jj).sum(axis=(-1, -2), keepdims=True)
    mk = (p * kk).sum(axis=(-1, -2), keepdims=True)
    return (p * ((jj - mj) ** 2 + (kk - mk) ** 2)).sum(axis=(-1, -2))


def test_fields_match_the_design(ok):
    M, N = SMALL["spatial"]
    assert ok.deflection_map.shape == (M, N, 9, 9) and ok.deflection_map.dtype == np.float32
    assert ok.psd.shape == (M, N, 2) and ok.psd.dtype == np.float32
    assert ok.intensity.shape == (M, N) and ok.intensity.dtype == np.float32
    assert ok.x_mm.shape == (N,) and ok.y_mm.shape == (M,) and ok.x_mm.dtype == np.float64
    assert np.all(np.diff(ok.x_mm) > 0) and np.all(np.diff(ok.y_mm) > 0)
    assert ok.object_mask.dtype == bool and ok.truth == []
    assert ok.angular == (9, 9) and ok.max_angle_deg == 20
    assert ok.scene_hash == sim.load_scene({"object": LENS}).hash()
    assert (ok.deflection_map.sum(axis=(2, 3)) <= 1 + 1e-5).all()
    np.testing.assert_allclose(ok.deflection_map.sum(axis=(2, 3)), ok.intensity, atol=1e-5)
    # psd: x component along columns, y along rows; a converging lens points to the axis
    m = N // 2
    assert ok.psd[m, 5, 0] > 0 > ok.psd[m, -6, 0]
    assert ok.psd[5, m, 1] > 0 > ok.psd[-6, m, 1]
    # undeflected light outside the part sits in the central bin
    assert ok.deflection_map[0, 0, 4, 4] == pytest.approx(1.0)
    assert not ok.object_mask[0, 0] and ok.object_mask[m, m]


def test_bubble_broadens_the_angular_distribution():
    # a wide detector keeps the strongly scattered light
    wide = {"max_angle_deg": 60, "rays_per_beam": 64}
    ok = _scan(**wide)
    r = _scan([{"kind": "bubble", "center_mm": [3.0, -2.0, 0.0], "radius_mm": 0.6}], **wide)
    (t,) = r.truth
    assert t.kind == "bubble" and t.center_mm == pytest.approx((3.0, -2.0))
    assert t.mask.sum() >= 4
    s_ok, s_def = _spread(ok.deflection_map), _spread(r.deflection_map)
    assert s_def[t.mask].mean() > 5 * s_ok[t.mask].mean() + 0.3
    # spread over many bins instead of one peak
    occupied = (r.deflection_map > 1e-3).sum(axis=(2, 3))
    inner = np.hypot(*np.meshgrid(r.x_mm, r.y_mm)) < 12  # away from the rim
    assert occupied[t.mask].max() >= 6 and occupied[~t.mask & inner].max() <= 2
    far = ~t.mask
    far[20:36, 26:42] = False
    np.testing.assert_array_equal(r.deflection_map[far], ok.deflection_map[far])


def test_absorber_lowers_intensity(ok):
    r = _scan([{"kind": "absorber", "center_mm": [-4.0, 3.0, 0.5], "radius_mm": 0.6}])
    (t,) = r.truth
    core = np.hypot(*np.meshgrid(r.x_mm + 4.0, r.y_mm - 3.0)) < 0.35
    assert (r.intensity[core] < 0.2).all()
    assert r.intensity[t.mask].mean() < 0.6 * ok.intensity[t.mask].mean()
    # refraction inside the glass tilts the paths a little: compare beyond a small margin
    far = np.hypot(*np.meshgrid(r.x_mm + 4.0, r.y_mm - 3.0)) > 0.6 + 0.5
    np.testing.assert_array_equal(r.intensity[far], ok.intensity[far])


def test_shape_defect_shifts_the_peaks(ok):
    r = _scan([{"kind": "surface_cut", "center_mm": [4.0, 3.0, -3.2], "radius_mm": 1.5}])
    (t,) = r.truth
    assert t.kind == "surface_cut" and 20 <= t.mask.sum() <= 60
    dpsd = np.linalg.norm(r.psd - ok.psd, axis=-1)
    # the peak moves by whole bins inside the cut, nothing changes far from it
    assert np.median(dpsd[t.mask]) > 0.05
    peak_ok = ok.deflection_map.reshape(*ok.intensity.shape, -1).argmax(-1)
    peak = r.deflection_map.reshape(*r.intensity.shape, -1).argmax(-1)
    assert (peak[t.mask] != peak_ok[t.mask]).mean() > 0.5
    X, Y = np.meshgrid(r.x_mm, r.y_mm)
    far = np.hypot(X - 4.0, Y - 3.0) > 2.5
    np.testing.assert_array_equal(r.psd[far], ok.psd[far])


def test_ior_change_alters_deflections_everywhere_but_the_centre(ok):
    r = _scan([{"kind": "ior_shift", "relative": 0.10}])
    (t,) = r.truth
    np.testing.assert_array_equal(t.mask, r.object_mask)
    X, Y = np.meshgrid(r.x_mm, r.y_mm)
    rho = np.hypot(X, Y)
    d = np.linalg.norm(r.psd - ok.psd, axis=-1)
    ring = (rho > 4) & (rho < 11)
    assert (d[ring] > 0.003).all()
    # the change grows from zero at the centre (tangent ∝ height there)
    assert d[rho < 0.5].max() < 0.1 * np.median(d[ring])
    # stronger focusing: |tangent| grows by about Δn / (n - 1) ≈ 0.15 / 0.515 at mid heights
    ratio = np.linalg.norm(r.psd, axis=-1)[ring] / np.linalg.norm(ok.psd, axis=-1)[ring]
    assert np.median(ratio) == pytest.approx(1 + 0.151509 / 0.51509, rel=0.05)


def test_lateral_shift_moves_everything(ok):
    step = SMALL["field_mm"][0] / SMALL["spatial"][1]
    r = _scan(pose={"shift_mm": [2 * step, -3 * step, 0.0]})
    moved = np.roll(np.roll(ok.psd, 2, axis=1), -3, axis=0)
    np.testing.assert_allclose(r.psd[5:-5, 5:-5], moved[5:-5, 5:-5], atol=1e-6)
    np.testing.assert_array_equal(r.object_mask[5:-5, 5:-5],
                                  np.roll(np.roll(ok.object_mask, 2, 1), -3, 0)[5:-5, 5:-5])


def test_axial_shift_changes_the_inverse_light_field_image_only():
    base = {"object": LENS, "camera": {"shape": [24, 24], "pixel_mm": 0.8,
                                       "samples_per_pixel": 16}}
    shifted = {**base, "pose": {"shift_mm": [0.0, 0.0, 2.0]}}
    a = sim.render_camera(base, "collimated", cache=False).image()
    b = sim.render_camera(shifted, "collimated", cache=False).image()
    np.testing.assert_allclose(a, b, atol=0.15)  # parallel rays of sight: barely visible
    # the light-field generator's rays hit the display at other pixels
    la = sim.render_camera(base, "lfg", cache=False).transport
    lb = sim.render_camera(shifted, "lfg", cache=False).transport
    assert abs(la - lb).sum() > 0.3 * la.sum()


def test_scratch_spreads_light_along_its_strip():
    plate = {"kind": "plate", "width_mm": 20, "height_mm": 20, "thickness_mm": 2}
    scene = {"object": plate, "defects": [{"kind": "scratch", "start_mm": [-6, 1],
                                           "end_mm": [6, 1], "width_mm": 1.0,
                                           "roughness_deg": 3.0, "grain_mm": 0.02}]}
    r = sim.render_scanner(scene, spatial=(20, 20), field_mm=(20, 20), angular=(9, 9),
                           max_angle_deg=4, rays_per_beam=64, cache=False)
    (t,) = r.truth
    assert t.kind == "scratch" and t.mask.sum() > 10
    s = _spread(r.deflection_map)
    assert s[t.mask].mean() > 0.3 and s[~t.mask].max() < 1e-9
    # deterministic
    r2 = sim.render_scanner(scene, spatial=(20, 20), field_mm=(20, 20), angular=(9, 9),
                            max_angle_deg=4, rays_per_beam=64, cache=False)
    np.testing.assert_array_equal(r.deflection_map, r2.deflection_map)


@pytest.mark.parametrize("name", ["gob-particles", "headlamp-features", "doorglass-scratch",
                                  "vial-ok", "lens-cylindrical"])
def test_other_objects_render_with_their_defects(name):
    scene = sim.load_scene(name)
    # sample finer than the smallest defect so that beams meet every one of them
    wx, wy = scene.scanner.field_mm
    spatial = (int(np.ceil(wy / 0.3)), int(np.ceil(wx / 0.3)))
    r = sim.render_scanner(scene, spatial=spatial, rays_per_beam=16, cache=False)
    assert 0.3 < r.object_mask.mean() < 1.0
    assert np.isfinite(r.psd).all() and (r.intensity <= 1 + 1e-5).all()
    assert len(r.truth) == len(scene.defects)
    ok = sim.render_scanner(scene.with_updates(defects=[]), spatial=spatial, rays_per_beam=16,
                            cache=False)
    for t in r.truth:
        if t.mask.any() and t.kind in ("bubble", "absorber", "surface_cut"):
            changed = ((np.abs(r.psd - ok.psd).max(-1) > 1e-6)
                       | (np.abs(r.intensity - ok.intensity) > 1e-6))
            assert changed[t.mask].any(), t.name


def test_vial_wall_and_shift_change_the_deflections():
    a = sim.render_scanner("vial-ok", spatial=(8, 48), rays_per_beam=4, cache=False)
    b = sim.render_scanner("vial-thickwall", spatial=(8, 48), rays_per_beam=4, cache=False)
    c = sim.render_scanner("vial-shift2mm", spatial=(8, 48), rays_per_beam=4, cache=False)
    inside = a.object_mask
    assert np.abs(a.psd - b.psd)[inside].max() > 0.02
    assert np.abs(a.psd - c.psd)[inside].max() > 0.05


CAM = {"shape": [32, 32], "pixel_mm": 0.8, "samples_per_pixel": 16}


def test_camera_emitters_and_transport_shapes():
    scene = {"object": LENS, "camera": CAM}
    for emitter in sim.EMITTERS:
        c = sim.render_camera(scene, emitter, cache=False)
        H, W = c.image_shape
        P = c.emitter_shape[0] * c.emitter_shape[1]
        assert c.transport.shape == (H * W, P) and c.transport.dtype == np.float32
        assert c.transport.format == "csr"
        rows = np.asarray(c.transport.sum(axis=1)).ravel()
        assert (rows <= 1 + 1e-5).all()
        assert c.x_mm.shape == (W,) and c.object_mask.shape == (H, W)
        img = c.image(np.ones(c.emitter_shape, np.float32))
        np.testing.assert_allclose(img.ravel(), rows, rtol=1e-5)
    with pytest.raises(ValueError, match="emitter 'laser'"):
        sim.render_camera(scene, "laser")


def test_bright_field_shows_absorbers_and_hides_bubbles():
    scene = {"object": LENS, "camera": CAM,
             "defects": [{"kind": "absorber", "center_mm": [-4, 0, 0], "radius_mm": 0.8},
                         {"kind": "bubble", "center_mm": [4, 0, 0], "radius_mm": 0.8}]}
    c = sim.render_camera(scene, "area", cache=False)
    img = c.image()
    absorber, bubble = c.truth
    assert img[absorber.mask].min() < 0.2
    assert img[bubble.mask].mean() > 0.7  # barely visible in bright field (7.2.1.1)
    ok = sim.render_camera({"object": LENS, "camera": CAM}, "area", cache=False).image()
    assert (ok[c.object_mask] > 0.9).all()


def test_collimated_light_passes_only_near_the_centre():
    c = sim.render_camera({"object": LENS, "camera": CAM}, "collimated", cache=False)
    img = c.image()
    X, Y = np.meshgrid(c.x_mm, c.y_mm)
    rho = np.hypot(X, Y)
    assert img[rho < 0.6].mean() > 0.15
    assert img[(rho > 4) & (rho < 12)].max() == 0.0
    assert img[rho > 13.5].mean() > 0.15  # outside the lens, the light is undeflected


def test_schlieren_pixel_encodes_the_deflection():
    c = sim.render_camera({"object": LENS, "camera": CAM}, "schlieren", cache=False)
    e = c.emitter
    T = c.transport.tocoo()
    cols = c.emitter_shape[1]
    W = c.image_shape[1]
    # display x of the lit pixel = -f tan α of the illuminating beam (4.3.2); the beam that
    # the converging lens turns parallel at height x has tan α = x / EFL, so display x =
    # -f · x / EFL (EFL 50 mm, f 100 mm)
    disp_x = ((T.col % cols) + 0.5 - cols / 2) * e["pixel_mm"]
    cam_x = c.x_mm[T.row % W]
    sel = np.abs(cam_x) < 6
    slope = np.polyfit(cam_x[sel], disp_x[sel], 1, w=T.data[sel])[0]
    assert slope == pytest.approx(-e["focal_mm"] / 50.0, rel=0.1)


def test_progress_blocks_give_the_same_render():
    calls = []
    scene = {"object": LENS, "defects": [{"kind": "bubble", "center_mm": [1, 1, 0],
                                          "radius_mm": 0.5}]}
    kw = {"spatial": (23, 17), "field_mm": (20, 20), "rays_per_beam": 4, "cache": False}
    a = sim.render_scanner(scene, **kw)
    b = sim.render_scanner(scene, **kw, progress=lambda d, t: calls.append((d, t)))
    np.testing.assert_array_equal(a.deflection_map, b.deflection_map)
    np.testing.assert_array_equal(a.truth[0].mask, b.truth[0].mask)
    assert calls[-1] == (23, 23) and len(calls) > 5
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)
    f = sim.render_scanner(scene, **kw, sampling="object_plane")
    g = sim.render_scanner(scene, **kw, sampling="object_plane", progress=lambda d, t: None)
    np.testing.assert_allclose(f.deflection_map, g.deflection_map, atol=1e-6)
    cam = {**scene, "camera": {"shape": [15, 9], "pixel_mm": 1.0, "samples_per_pixel": 4}}
    calls.clear()
    c = sim.render_camera(cam, "display", cache=False)
    d = sim.render_camera(cam, "display", cache=False, progress=lambda d, t: calls.append(d))
    assert (c.transport != d.transport).nnz == 0 and calls[-1] == 15


def test_render_setup_names():
    scene = {"object": LENS, "scanner": {"spatial": [6, 6], "rays_per_beam": 1},
             "camera": {"shape": [6, 6], "samples_per_pixel": 1}}
    assert sim.SETUPS == ("scanner", "lf4f", *sim.EMITTERS)
    assert sim.render_setup(scene, "scanner", cache=False).sampling == "beam"
    assert sim.render_setup(scene, "lf4f", cache=False).sampling == "object_plane"
    assert sim.render_setup(scene, "schlieren", cache=False).emitter_kind == "schlieren"
    with pytest.raises(ValueError, match="setup 'xray'"):
        sim.render_setup(scene, "xray")


def test_bad_setup_arguments_are_value_errors():
    with pytest.raises(ValueError, match=r"render_scanner: invalid setup .*spatial"):
        sim.render_scanner({"object": LENS}, spatial=(0, 3), cache=False)
    with pytest.raises(ValueError, match=r"max_angle_deg"):
        sim.render_scanner({"object": LENS}, max_angle_deg=95, cache=False)
    with pytest.raises(ValueError, match=r"render_camera: invalid camera setup .*pixel_mm"):
        sim.render_camera({"object": LENS}, "area", pixel_mm=-1, cache=False)


def test_inverse_light_field_reveals_the_thesis_defects():
    # 7.2.1: teach on the defect-free lens (the display pixel that lights each camera pixel
    # best), then every defect kind darkens its region; the axial shift darkens the part
    cam = {"shape": [40, 40], "pixel_mm": 0.4, "acceptance_deg": 0.5, "samples_per_pixel": 16}

    def transport(name):
        scene = sim.load_scene(name).with_updates(camera=cam)
        return sim.render_camera(scene, "lfg", cache=False)

    ref = transport("lens-biconvex-ok")
    T = ref.transport
    p = np.zeros(T.shape[1], np.float32)
    for i in range(T.shape[0]):
        a, b = T.indptr[i], T.indptr[i + 1]
        if b > a:
            p[T.indices[a + np.argmax(T.data[a:b])]] = 1.0
    img_ref = (T @ p).reshape(ref.image_shape)
    X, Y = np.meshgrid(ref.x_mm, ref.y_mm)
    inner = np.hypot(X, Y) < 5  # deflections within the generator's ±6.1° there
    assert img_ref[inner].mean() > 0.4
    for name in ("lens-biconvex-bubble", "lens-biconvex-absorber", "lens-biconvex-shape"):
        c = transport(name)
        img = (c.transport @ p).reshape(c.image_shape)
        seen = [t for t in c.truth if (t.mask & inner).any()]
        assert seen, name
        for t in seen:
            assert img[t.mask].mean() < 0.5 * img_ref[t.mask].mean(), (name, t.name)
    for name, factor in (("lens-biconvex-ior10", 0.3), ("lens-biconvex-shift", 0.95)):
        img = (transport(name).transport @ p).reshape(ref.image_shape)
        assert img[inner].mean() < factor * img_ref[inner].mean(), name


def test_fresnel_losses_only_when_the_setup_asks():
    kw = {"spatial": (5, 5), "field_mm": (2, 2), "rays_per_beam": 1, "cache": False}
    plain = sim.render_scanner({"object": LENS}, **kw)
    lossy = sim.render_scanner({"object": LENS}, fresnel=True, **kw)
    np.testing.assert_allclose(plain.intensity, 1.0, atol=1e-6)
    r = ((1.51509 - 1) / (1.51509 + 1)) ** 2
    np.testing.assert_allclose(lossy.intensity, (1 - r) ** 2, rtol=1e-3)
    np.testing.assert_allclose(lossy.psd, plain.psd, atol=1e-7)  # directions unchanged


def test_large_renders_go_in_blocks_with_the_same_result(monkeypatch):
    from sim import render as render_mod

    cam = {"object": LENS, "camera": {"shape": [12, 10], "pixel_mm": 1.0,
                                      "samples_per_pixel": 8}}
    whole = sim.render_camera(cam, "lfg", cache=False)
    lf = sim.render_scanner(cam, spatial=(9, 9), sampling="object_plane", rays_per_beam=4,
                            cache=False)
    monkeypatch.setattr(render_mod, "_RAYS_PER_BLOCK", 100)  # 1 row of 10 x 8 rays a block
    blocks = sim.render_camera(cam, "lfg", cache=False)
    assert (whole.transport != blocks.transport).nnz == 0
    lf_blocks = sim.render_scanner(cam, spatial=(9, 9), sampling="object_plane",
                                   rays_per_beam=4, cache=False)
    np.testing.assert_allclose(lf.deflection_map, lf_blocks.deflection_map, atol=1e-6)


def test_fresnel_reflection_mode_splits_light_as_the_slab_formula():
    # incoherent multiple reflections in a slab: T = (1 - R) / (1 + R) at normal incidence
    plate = {"object": {"kind": "plate", "width_mm": 20, "height_mm": 20, "thickness_mm": 2,
                        "ior": 1.5}}
    kw = {"spatial": (8, 8), "field_mm": (8, 8), "rays_per_beam": 256, "cache": False}
    r = sim.render_scanner(plate, fresnel="reflect", **kw)
    R = 0.04
    assert float(r.intensity.mean()) == pytest.approx((1 - R) / (1 + R), abs=0.01)
    assert r.intensity.max() < 1.0
    again = sim.render_scanner(plate, fresnel="reflect", **kw)
    np.testing.assert_array_equal(r.intensity, again.intensity)  # deterministic
    c = sim.render_camera({**plate, "camera": {"shape": [8, 8], "pixel_mm": 1.0,
                                              "samples_per_pixel": 64, "fresnel": "reflect"}},
                          "area", cache=False)
    assert float(c.image().mean()) == pytest.approx((1 - R) / (1 + R), abs=0.02)


def test_a_defects_truth_is_its_compact_image_not_every_ray_that_met_it():
    # Tilted 5°, the gob's end face takes light that runs along the part and passes its
    # particles: those samples, far from where the particle is seen, are not its truth
    # (they diluted its CNR and moved its centre by ~9 mm before).
    scene = sim.load_scene("gob-particles").model_copy(
        update={"pose": sim.load_scene("gob-particles").pose.model_copy(
            update={"tilt_deg": (5.0, 0.0)})})
    r = sim.render_scanner(scene, spatial=(48, 36), angular=(5, 5), cache=False)
    for t in r.truth:
        ys, xs = np.nonzero(t.mask)
        assert ys.size, t.name
        cx, cy = r.x_mm[xs].mean(), r.y_mm[ys].mean()
        # the spot is where the part shows the defect: within its radius plus the
        # refraction's sideways view (≤ 3 mm in x through the cylinder) and a few samples
        assert abs(cy - t.center_mm[1]) < t_radius(scene, t.name) + 1.5, (t.name, cy)
        assert abs(cx - t.center_mm[0]) < 3.5, (t.name, cx)
        span = max(np.ptp(r.x_mm[xs]), np.ptp(r.y_mm[ys]))
        assert span < 3.0, (t.name, span)


def t_radius(scene, name):
    return next(d.radius_mm for d in scene.defects if d.name == name)


def test_compacting_a_truth_keeps_the_connected_spot_nearest_its_projection():
    from sim.render import _compact

    m = np.zeros((20, 20), bool)
    m[3:7, 3:7] = True  # the spot
    m[8, 8] = True  # diagonal neighbour of a piece one sample off: joined
    m[7, 3] = False
    m[15, 15] = m[17, 2] = True  # strays
    axis = np.arange(20.0)
    out = _compact(m, axis, axis, (4.0, 4.0))
    assert out[3:7, 3:7].all() and out[8, 8] and not out[15, 15] and not out[17, 2]
    # the nearest spot to the projection, not the largest: a one-sample direct view
    # beats a larger stray region far off
    far = _compact(m, axis, axis, (2.0, 17.0))
    assert far[17, 2] and far.sum() == 1
    assert not _compact(np.zeros((4, 4), bool), axis[:4], axis[:4], (0.0, 0.0)).any()

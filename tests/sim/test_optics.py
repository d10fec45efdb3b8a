"""Optics checked against catalogue lenses and the light-field generator's equations."""

from __future__ import annotations

import math

import numpy as np
import pytest

import sim

N_BK7 = 1.51509  # N-BK7 at 632.8 nm

LA1131 = {"kind": "lens", "diameter_mm": 25.4, "center_thickness_mm": 5.34,
          "front_radius_mm": 25.75, "back_radius_mm": None, "ior": N_BK7}
LB1471 = {"kind": "lens", "diameter_mm": 25.4, "center_thickness_mm": 5.24,
          "front_radius_mm": 50.60, "back_radius_mm": -50.60, "ior": N_BK7}


def _meridional_exit_tangent(h, r1, r2, tc, n):
    """Exact 2-D trace of a ray parallel to the axis at height h through two surfaces.

    Written independently of the simulator: surfaces as circles (or lines when the radius
    is None), vertices at z = 0 and z = tc, vector Snell's law in the meridional plane.
    """

    def refract(d, normal, n1, n2):
        d = d / np.linalg.norm(d)
        normal = normal / np.linalg.norm(normal)
        if np.dot(normal, d) > 0:
            normal = -normal
        cosi = -np.dot(normal, d)
        eta = n1 / n2
        k = 1 - eta**2 * (1 - cosi**2)
        return eta * d + (eta * cosi - math.sqrt(k)) * normal

    def hit(p, d, vertex, radius):
        if radius is None:
            t = (vertex - p[1]) / d[1]
            return p + t * d, np.array([0.0, 1.0])
        c = np.array([0.0, vertex + radius])
        q = p - c
        b = np.dot(q, d)
        disc = b * b - (np.dot(q, q) - radius * radius)
        t = -b - math.sqrt(disc) if radius > 0 else -b + math.sqrt(disc)
        x = p + t * d
        return x, x - c

    p = np.array([h, -10.0])  # (y, z)
    d = np.array([0.0, 1.0])
    p, nrm = hit(p, d, 0.0, r1)
    d = refract(d, nrm, 1.0, n)
    p, nrm = hit(p, d / np.linalg.norm(d), tc, r2)
    d = refract(d / np.linalg.norm(d), nrm, n, 1.0)
    return d[0] / d[1]


@pytest.mark.parametrize(("obj", "efl"), [(LA1131, 49.99), (LB1471, 50.00)])
def test_catalogue_lens_focal_length_from_psd_slope(obj, efl):
    # pencil beams on a line through the axis; tangent = -h / EFL paraxially, plus odd
    # aberration terms that the fit absorbs
    r = sim.render_scanner({"object": obj}, spatial=(1, 41), field_mm=(4.1, 0.1),
                           rays_per_beam=1, angular=(3, 3), max_angle_deg=30, cache=False)
    x, t = r.x_mm, r.psd[0, :, 0].astype(float)
    coef = np.linalg.lstsq(np.stack([x, x**3, x**5], 1), t, rcond=None)[0]
    assert -1 / coef[0] == pytest.approx(efl, rel=0.002)
    np.testing.assert_allclose(r.psd[0, :, 1], 0.0, atol=1e-7)  # no y deflection on y = 0


@pytest.mark.parametrize("obj", [LA1131, LB1471])
@pytest.mark.parametrize("flip", [False, True])
def test_exit_tangent_at_8mm_matches_an_exact_meridional_trace(obj, flip):
    # beams at x = ±8 mm (flip: along y instead of x)
    spatial, field = ((2, 1), (0.1, 32.0)) if flip else ((1, 2), (32.0, 0.1))
    r = sim.render_scanner({"object": obj}, spatial=spatial, field_mm=field, rays_per_beam=1,
                           angular=(3, 3), max_angle_deg=30, cache=False)
    expected = _meridional_exit_tangent(8.0, obj["front_radius_mm"], obj["back_radius_mm"],
                                        obj["center_thickness_mm"], obj["ior"])
    if flip:
        assert r.y_mm[1] == pytest.approx(8.0)
        assert float(r.psd[1, 0, 1]) == pytest.approx(-abs(expected), abs=1e-6)
        assert float(r.psd[0, 0, 1]) == pytest.approx(abs(expected), abs=1e-6)
    else:
        assert r.x_mm[1] == pytest.approx(8.0)
        assert float(r.psd[0, 1, 0]) == pytest.approx(-abs(expected), abs=1e-6)
        assert float(r.psd[0, 0, 0]) == pytest.approx(abs(expected), abs=1e-6)
    assert expected < 0


def test_lfg_total_range_eq_3_2():
    c = sim.render_camera({"object": {"kind": "none"},
                           "emitters": {"lfg": {"f_ml_mm": 3.0, "lens_diameter_mm": 0.645,
                                                "pitch_mm": 0.65, "lens_grid": [4, 4],
                                                "display": [40, 40],
                                                "display_pixel_mm": 0.0645}}},
                          "lfg", shape=(4, 4), pixel_mm=0.5, samples_per_pixel=4, cache=False)
    assert c.emitter["total_range_deg"] == pytest.approx(12.27, abs=0.005)


def _lfg_scene(tilt_y_deg, crosstalk=0.0, rotation_deg=0.0):
    return {"object": {"kind": "none"},
            "emitters": {"lfg": {"distance_mm": 10.0, "lens_grid": [6, 6], "pitch_mm": 0.65,
                                 "lens_diameter_mm": 0.645, "f_ml_mm": 3.0,
                                 "display": [130, 130], "display_pixel_mm": 0.03,
                                 "display_offset_mm": [0.011, -0.007],
                                 "tilt_deg": [0.0, tilt_y_deg], "crosstalk": crosstalk,
                                 "rotation_deg": rotation_deg}}}


def _lfg_render(scene):
    return sim.render_camera(scene, "lfg", shape=(26, 26), pixel_mm=0.15,
                             samples_per_pixel=16, acceptance_deg=0.05, cache=False)


@pytest.mark.parametrize("alpha_deg", [0.0, 2.0, -4.0, 5.5])
def test_lfg_angle_follows_eq_3_1(alpha_deg):
    # rays seen by the telecentric camera leave the generator at the tilt angle α in its own
    # frame: they come from display points δ = f_ML tan α away from the lens centres
    c = _lfg_render(_lfg_scene(alpha_deg))
    e = c.emitter
    T = c.transport.tocoo()
    U = c.emitter_shape[1]
    col = (T.col % U + 0.5) * e["display_pixel_mm"] - U * e["display_pixel_mm"] / 2 + 0.011
    # weighted mean display x per camera pixel, minus the centre of the lens it looks through
    lens_x = e["lens_centers_mm"][:, 0]
    w = T.data
    cam_x = c.x_mm[T.row % c.image_shape[1]] / math.cos(math.radians(alpha_deg))
    nearest = lens_x[np.argmin(np.abs(cam_x[:, None] - lens_x[None, :]), axis=1)]
    delta = np.sum(w * (col - nearest)) / np.sum(w)
    # the camera looks along -z; in the generator frame the ray has tan = tan(α) along x
    assert abs(delta) == pytest.approx(3.0 * math.tan(math.radians(abs(alpha_deg))),
                                       abs=0.6 * e["display_pixel_mm"])
    assert w.sum() > 0


def test_lfg_central_pixels_are_the_parallel_light_sources():
    c = _lfg_render(_lfg_scene(0.0, rotation_deg=3.0))
    e = c.emitter
    central = {int(r) * c.emitter_shape[1] + int(q) for r, q in e["central_pixels"]}
    T = c.transport.tocsr()
    lit = set(np.unique(T.indices[T.data > 0]).tolist())
    # light parallel to the axis comes from the central pixel of each lens (or a pixel
    # next to it, for rays of sight within the tiny stop cone)
    assert central <= lit  # every lens's central pixel is seen
    rc = np.array([(i // c.emitter_shape[1], i % c.emitter_shape[1]) for i in lit])
    dist = np.min(np.abs(rc[:, None, :] - e["central_pixels"][None, :, :]).max(-1), axis=1)
    assert dist.max() <= 1
    # the ground truth is the display pixel under each lens centre
    assert (e["central_pixels"] >= 0).all()
    assert len(central) == len(e["lens_centers_mm"]) == 36


def test_lfg_beyond_the_range_needs_crosstalk():
    half = math.degrees(math.atan(0.645 / 2 / 3.0))  # 6.135°
    inside = _lfg_render(_lfg_scene(half - 0.3))
    outside = _lfg_render(_lfg_scene(half + 0.3))
    cross = _lfg_render(_lfg_scene(half + 0.3, crosstalk=1.0))
    assert inside.transport.sum() > 0
    assert outside.transport.sum() == 0
    assert cross.transport.sum() > 0.5 * inside.transport.sum()


def test_4f_camera_bins_at_the_plane_of_focus():
    # a lens shifted along z: the 4f camera sees the deflection at the plane of focus, and
    # with a flat object (no deflection) every cell holds its own power
    flat = sim.render_scanner({"object": {"kind": "plate", "thickness_mm": 2}},
                              spatial=(8, 8), field_mm=(8, 8), sampling="object_plane",
                              rays_per_beam=16, cache=False)
    np.testing.assert_allclose(flat.intensity, 1.0, atol=1e-6)
    assert (flat.deflection_map[..., 4, 4] > 0.999).all()
    lens = sim.render_scanner({"object": LB1471}, spatial=(16, 16), field_mm=(16, 16),
                              sampling="object_plane", rays_per_beam=16, max_angle_deg=20,
                              cache=False)
    beam = sim.render_scanner({"object": LB1471}, spatial=(16, 16), field_mm=(16, 16),
                              rays_per_beam=16, max_angle_deg=20, cache=False)
    # converging light: deflection tangents agree with the scanner's to first order
    np.testing.assert_allclose(lens.psd[8, 2:14, 0], beam.psd[8, 2:14, 0], atol=0.01)
    assert lens.sampling == "object_plane"


def _thick_lens_efl(r1, r2, d, n):
    c1 = 0.0 if r1 is None else 1 / r1
    c2 = 0.0 if r2 is None else 1 / r2
    return 1 / ((n - 1) * (c1 - c2 + (n - 1) * d * c1 * c2 / n))


@pytest.mark.parametrize(("r1", "r2", "d"), [
    (40.0, -60.0, 5.0),     # biconvex, unequal radii
    (None, -25.75, 5.34),   # plano-convex, curved side away from the source
    (30.0, 60.0, 4.0),      # positive meniscus
    (-40.0, 40.0, 2.0),     # biconcave
    (60.0, 30.0, 3.0),      # negative meniscus
])
def test_every_lens_form_follows_the_thick_lens_formula(r1, r2, d):
    obj = {"kind": "lens", "diameter_mm": 20.0, "center_thickness_mm": d,
           "front_radius_mm": r1, "back_radius_mm": r2, "ior": N_BK7}
    r = sim.render_scanner({"object": obj}, spatial=(1, 41), field_mm=(4.1, 0.1),
                           rays_per_beam=1, angular=(3, 3), max_angle_deg=30, cache=False)
    x, t = r.x_mm, r.psd[0, :, 0].astype(float)
    coef = np.linalg.lstsq(np.stack([x, x**3, x**5], 1), t, rcond=None)[0]
    assert -1 / coef[0] == pytest.approx(_thick_lens_efl(r1, r2, d, N_BK7), rel=0.002)


def test_cylindrical_lens_focuses_along_x_only():
    obj = {"kind": "lens", "cylindrical": True, "aperture": "square", "diameter_mm": 20.0,
           "center_thickness_mm": 5.0, "front_radius_mm": 30.0, "back_radius_mm": None,
           "ior": N_BK7}
    r = sim.render_scanner({"object": obj}, spatial=(21, 21), field_mm=(4.2, 4.2),
                           rays_per_beam=1, angular=(3, 3), max_angle_deg=30, cache=False)
    np.testing.assert_allclose(r.psd[..., 1], 0.0, atol=1e-7)
    x, t = r.x_mm, r.psd[:, :, 0].astype(float)
    assert np.ptp(t, axis=0).max() < 1e-6  # the same deflection along every line (y)
    coef = np.linalg.lstsq(np.stack([x, x**3, x**5], 1), t[10], rcond=None)[0]
    assert -1 / coef[0] == pytest.approx(_thick_lens_efl(30.0, None, 5.0, N_BK7), rel=0.002)

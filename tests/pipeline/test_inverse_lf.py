"""Inverse light-field teach and inspect on a synthetic camera-to-display transport."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy import ndimage

from pipeline import inverse_lf as ilf
from pipeline import multiplex as mx

H, W = 40, 48
V, U = 90, 110
SIGMA = 2.0
GAIN = 400.0


def _transport(shift_px=0.0, scale=1.0, defects=()):
    """Each camera pixel sees one display pixel through a 'lens' (a radial warp).

    ``defects``: (row, col, radius, kind) with kind 'absorber' (no light) or
    'bubble' (light comes from a far-away display pixel).
    """
    m, n = np.mgrid[0:H, 0:W]
    xc, yc = (W - 1) / 2, (H - 1) / 2
    r2 = ((n - xc) ** 2 + (m - yc) ** 2) / (W / 2) ** 2
    warp = 1.0 + 0.6 * scale * r2  # stronger deflection towards the rim
    du = U / 2 + (n - xc + shift_px) * 1.6 * warp
    dv = V / 2 + (m - yc) * 1.6 * warp
    pu, pv = np.rint(du).astype(int), np.rint(dv).astype(int)
    seen = (pu >= 0) & (pu < U) & (pv >= 0) & (pv < V)
    rng = np.random.default_rng(1)
    extra_r, extra_c, extra_v = [], [], []
    for row, col, rad, kind in defects:
        d = np.hypot(m - row, n - col) <= rad
        seen &= ~d
        if kind == "bubble":
            # A bubble scatters: its pixels collect a little light from many
            # display pixels, most of it leaves the telecentric stop.
            for i in np.flatnonzero(d.ravel()):
                extra_r += [i] * 40
                extra_c += list(rng.choice(V * U, size=40, replace=False))
                extra_v += [0.2 * GAIN / 40] * 40
    rows = np.flatnonzero(seen.ravel())
    cols = (pv * U + pu).ravel()[rows]
    data = np.concatenate([np.full(rows.size, GAIN), extra_v])
    ij = (np.concatenate([rows, extra_r]).astype(int), np.concatenate([cols, extra_c]).astype(int))
    return sp.csr_matrix((data, ij), shape=(H * W, V * U))


def _snap(t, pattern, rng):
    img = (t @ pattern.ravel().astype(np.float64)).reshape(H, W) + 20.0
    return img + rng.normal(0, SIGMA, img.shape)


def _teach(t, rng):
    coords = {}
    valid = np.ones((H, W), dtype=bool)
    for axis, size in (("u", U), ("v", V)):
        planes = mx.coded_bit_planes(size)
        pats, coms = [], []
        for plane in planes:
            disp = np.broadcast_to(plane[None, :], (V, U)) if axis == "u" else np.broadcast_to(
                plane[:, None], (V, U)
            )
            pats.append(_snap(t, disp, rng))
            coms.append(_snap(t, ~disp, rng))
        c, ok = mx.decode_coded_series(np.array(pats), np.array(coms), size=size, noise_sigma=SIGMA)
        coords[axis] = c
        valid &= ok
    field = ilf.inverse_light_field(coords["u"], coords["v"], valid, display_shape=(V, U))
    dark = _snap(t, np.zeros((V, U), bool), rng)
    reference = _snap(t, field, rng)
    _snap(t, np.ones((V, U), bool), rng)  # the pose image (every display pixel on)
    mask = ilf.inspectable_mask(reference, dark=dark, noise_sigma=SIGMA, valid=valid)
    n_images = 2 * (len(mx.coded_bit_planes(U)) + len(mx.coded_bit_planes(V))) + 3
    return field, reference, dark, mask, n_images


def test_teach_image_count():
    assert ilf.teach_image_count((V, U)) == 2 * (7 + 7) + 3
    assert ilf.teach_image_count((2160, 3840)) == 2 * (12 + 12) + 3


def test_defects_found_at_their_positions_and_clean_part_passes():
    rng = np.random.default_rng(0)
    field, reference, dark, mask, n_images = _teach(_transport(), rng)
    assert n_images == ilf.teach_image_count((V, U))
    assert mask.mean() > 0.8  # most of the part is inspectable
    clean = ilf.inspect_inverse_lf(_snap(_transport(), field, rng), reference, mask, dark=dark)
    assert clean.reason is None and not clean.defects.any()
    defects = [(10, 12, 2.5, "absorber"), (28, 35, 2.0, "bubble")]
    bad = ilf.inspect_inverse_lf(
        _snap(_transport(defects=defects), field, rng), reference, mask, dark=dark
    )
    assert bad.reason is None
    m, n = np.mgrid[0:H, 0:W]
    for row, col, rad, _ in defects:
        region = np.hypot(m - row, n - col) <= rad
        assert bad.defects[region & mask].mean() > 0.9
    far = np.ones((H, W), bool)
    for row, col, rad, _ in defects:
        far &= np.hypot(m - row, n - col) > rad + 1
    assert not bad.defects[far].any()


@pytest.mark.parametrize("pose", [{"shift_px": 3.0}, {"scale": 1.3}])
def test_misaligned_or_wrong_type_gets_its_own_reason(pose):
    rng = np.random.default_rng(0)
    field, reference, dark, mask, _ = _teach(_transport(), rng)
    res = ilf.inspect_inverse_lf(_snap(_transport(**pose), field, rng), reference, mask, dark=dark)
    assert res.reason is not None and res.reason.startswith(ilf.REASON_MISALIGNED)
    assert res.dark_area_fraction > 0.5


def test_darkness_score_and_local_background():
    img = np.full((20, 20), 100.0)
    img[8:11, 8:11] = 25.0
    bg = ilf.local_background(img, size=9)
    assert np.allclose(bg, 100.0)
    score = ilf.darkness_score(img, bg, np.ones_like(img, bool), dark=0.0)
    assert score[9, 9] == pytest.approx(0.75) and score[0, 0] == 0.0


def test_validation():
    img = np.ones((4, 4))
    with pytest.raises(ValueError, match="shape"):
        ilf.darkness_score(img, np.ones((3, 3)), img > 0)
    with pytest.raises(ValueError, match="odd"):
        ilf.local_background(img, size=4)
    with pytest.raises(ValueError, match="dark_fraction"):
        ilf.inspect_inverse_lf(img, img, img > 0, dark_fraction=0)
    with pytest.raises(ValueError, match="share one shape"):
        ilf.inverse_light_field(np.zeros((2, 2), int), np.zeros((3, 2), int), img > 0,
                                display_shape=(4, 4))
    res = ilf.inspect_inverse_lf(img, img, np.zeros((4, 4), bool))
    assert res.reason is not None


def test_estimate_part_shift_finds_a_shift_and_prefers_the_smallest_along_a_flat_axis():
    rng = np.random.default_rng(3)
    ref = ndimage.gaussian_filter(rng.random((64, 64)), 2.0) * 1000.0 + 100.0
    cur = ndimage.shift(ref, (2.0, -3.5), order=1, mode="nearest")
    dy, dx, match = ilf.estimate_part_shift(ref, cur, dark=100.0)
    assert abs(dy - 2.0) < 0.2 and abs(dx + 3.5) < 0.2 and match > 0.9
    # A pattern that is the same along the rows (a vial along its axis): its row shift is
    # not seen, the smallest one that fits is taken.
    stripes = np.tile(ref[32], (64, 1))
    moved = np.tile(ndimage.shift(ref[32], 4, order=1, mode="nearest"), (64, 1))
    dy, dx, match = ilf.estimate_part_shift(stripes, moved)
    assert dy == 0.0 and abs(dx - 4.0) < 0.2 and match > 0.9
    # A broad pattern (the pose image's large lit areas): the correlation peak is round and
    # flat, the shift is still found to a fraction of a pixel, not rounded towards zero.
    broad = ndimage.gaussian_filter(rng.random((96, 96)), 8.0) * 4000.0 + 100.0
    for shift in ((2.6, -1.4), (-3.3, 4.5)):
        dy, dx, match = ilf.estimate_part_shift(
            broad, ndimage.shift(broad, shift, order=1, mode="nearest"), dark=100.0)
        assert abs(dy - shift[0]) < 0.2 and abs(dx - shift[1]) < 0.2 and match > 0.9
    # Something else in the field does not match.
    _, _, match = ilf.estimate_part_shift(ref, rng.random((64, 64)))
    assert match < ilf.MIN_POSE_MATCH


def test_lens_move_is_whole_lens_pitches_and_move_field_splits_fractions():
    px_per_mm = np.array([[15.5, 0.0], [0.0, 15.5]])
    (d_row, d_col), realised = ilf.lens_move((2.0, -0.1), px_per_mm, 10.0775)
    assert d_col == pytest.approx(3 * 10.0775) and d_row == 0.0
    assert realised[0] == pytest.approx(3 * 10.0775 / 15.5) and realised[1] == 0.0
    field = np.zeros((20, 30), bool)
    field[5, 5] = True
    assert np.argwhere(ilf.move_field(field, (0.0, 3.1))).tolist() == [[5, 8]]
    # 3.45 pixels: both neighbouring whole-pixel moves are lit
    assert np.argwhere(ilf.move_field(field, (0.0, 3.45))).tolist() == [[5, 8], [5, 9]]
    spread = ilf.move_field(field, (1.0, 0.0), spread_px=(1, 1))
    assert spread.sum() == 9 and spread[5:8, 4:7].all()
    # nothing comes in from outside the display
    assert not ilf.move_field(field, (0.0, 40.0)).any()


def test_display_px_per_mm_fits_the_pixels_seen_through_air():
    x = np.linspace(-10, 10, 50)
    y = np.linspace(-8, 8, 40)
    xx, yy = np.meshgrid(x, y)
    u = np.floor(300 + 15.5 * xx).astype(int)
    v = np.floor(300 + 15.5 * yy).astype(int)
    lens = np.hypot(xx, yy) < 5  # a part: its pixels follow its own deflection
    u[lens] = (300 + 8.0 * xx[lens]).astype(int)
    a = ilf.display_px_per_mm(u, v, np.ones(u.shape, bool), x, y, lens_pitch_px=10.0)
    assert a is not None and np.allclose(a, [[15.5, 0], [0, 15.5]], atol=0.1)
    # a part that fills the field: no map (take it from the LFG calibration)
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 600, u.shape)
    assert ilf.display_px_per_mm(noise, noise[::-1], np.ones(u.shape, bool), x, y,
                                 lens_pitch_px=10.0) is None

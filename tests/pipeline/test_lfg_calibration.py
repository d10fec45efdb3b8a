"""Central-pixel assignment (Fig. 3.4) and f_LF (Eq. 3.6) on a synthetic generator view."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.lfg_calibration import LfgCalibration, assign_central_pixels, f_lf

PITCH_PX = 10.37  # not an integer multiple: some lenses get several or no central pixels
PIXEL_MM = 0.05
GRID = (9, 11)
DISPLAY = (100, 120)  # (V, U)
ORIGIN = (5.1, 4.6)  # (u, v) of lens (0, 0)'s centre


def _synthetic_view(rotation_deg: float, rng, *, drop=()):
    """Decoded (u, v) per camera pixel as a telecentric camera would see the generator."""
    h, w = 150, 180
    x_mm = np.linspace(-0.4, 6.4, w)
    y_mm = np.linspace(-0.3, 5.4, h)
    xx, yy = np.meshgrid(x_mm, y_mm)
    c, s = np.cos(np.radians(rotation_deg)), np.sin(np.radians(rotation_deg))
    du = (c * xx - s * yy) / PIXEL_MM + 2.0
    dv = (s * xx + c * yy) / PIXEL_MM + 1.0
    lc = np.rint((du - ORIGIN[0]) / PITCH_PX).astype(int)
    lr = np.rint((dv - ORIGIN[1]) / PITCH_PX).astype(int)
    cu = ORIGIN[0] + PITCH_PX * lc
    cv = ORIGIN[1] + PITCH_PX * lr
    inside = (lc >= 0) & (lc < GRID[1]) & (lr >= 0) & (lr < GRID[0])
    r = np.hypot(du - cu, dv - cv)
    valid = inside & (r < 0.42 * PITCH_PX)  # dark gaps between lens apertures
    truth = np.full((*GRID, 2), -1)
    for i in range(GRID[0]):
        for j in range(GRID[1]):
            if (i, j) not in drop:
                truth[i, j] = np.rint([ORIGIN[1] + PITCH_PX * i, ORIGIN[0] + PITCH_PX * j])
    ok = valid.copy()
    ok[valid] = truth[lr[valid], lc[valid], 0] >= 0
    u = np.where(ok, truth[np.clip(lr, 0, GRID[0] - 1), np.clip(lc, 0, GRID[1] - 1), 1], -1)
    v = np.where(ok, truth[np.clip(lr, 0, GRID[0] - 1), np.clip(lc, 0, GRID[1] - 1), 0], -1)
    # A dimmer second candidate in the outer ring of some lenses (focus spot
    # straddling two display pixels, Fig. 3.4).
    weight = np.where(ok, 100.0, 0.0)
    ring = ok & (r > 0.3 * PITCH_PX) & (rng.uniform(size=ok.shape) < 0.5)
    u = np.where(ring, u + 1, u)
    weight = np.where(ring, 40.0, weight)
    return u.astype(np.int32), v.astype(np.int32), ok, x_mm, y_mm, weight, truth


@pytest.mark.parametrize("rotation_deg", [0.0, 1.5, -3.0])
def test_recovers_central_pixels_with_rotation(rotation_deg):
    rng = np.random.default_rng(0)
    drop = {(0, 3), (4, 4), (8, 10)}
    u, v, valid, x, y, weight, truth = _synthetic_view(rotation_deg, rng, drop=drop)
    cal = assign_central_pixels(
        u, v, valid, x, y, lens_grid=GRID, lens_pitch_px=PITCH_PX, f_ml_mm=3.0,
        display_shape=DISPLAY, weight=weight,
    )
    have = truth[..., 0] >= 0
    hit = np.all(cal.central_pixels == truth, axis=-1) & have
    assert hit.sum() >= 0.99 * have.sum()
    assert set(cal.unusable_lenses) == drop
    assert cal.candidates[have].max() >= 2  # several candidates were seen and resolved
    assert cal.display_pixel_mm == pytest.approx(PIXEL_MM, rel=0.02)


def test_given_lens_origin_and_serialisation():
    rng = np.random.default_rng(0)
    u, v, valid, x, y, weight, truth = _synthetic_view(0.0, rng)
    cal = assign_central_pixels(
        u, v, valid, x, y, lens_grid=GRID, lens_pitch_px=PITCH_PX, f_ml_mm=3.0,
        display_shape=DISPLAY, weight=weight, lens_origin_px=ORIGIN,
    )
    assert np.array_equal(cal.central_pixels, truth)
    back = LfgCalibration.from_dict(cal.to_dict())
    assert np.array_equal(back.central_pixels, cal.central_pixels)
    assert np.allclose(back.world_to_display, cal.world_to_display)
    with pytest.raises(ValueError, match="calibration record"):
        LfgCalibration.from_dict({"usable": []})


def test_f_lf_central_pixel_plus_angle_offset():
    rng = np.random.default_rng(0)
    u, v, valid, x, y, weight, truth = _synthetic_view(0.0, rng, drop={(2, 2)})
    cal = assign_central_pixels(
        u, v, valid, x, y, lens_grid=GRID, lens_pitch_px=PITCH_PX, f_ml_mm=3.0,
        display_shape=DISPLAY, weight=weight,
    )
    # World position of lens (3, 5)'s centre (inverse of the synthetic map).
    xc = ((ORIGIN[0] + PITCH_PX * 5) - 2.0) * PIXEL_MM
    yc = ((ORIGIN[1] + PITCH_PX * 3) - 1.0) * PIXEL_MM
    px, ok = f_lf(cal, xc, yc, 0.0, 0.0)
    assert ok and np.array_equal(px, truth[3, 5])
    # tan θ = -δ/f: +3 display pixels in u is θ = atan(-3·0.05/3).
    theta = np.degrees(np.arctan(-3 * PIXEL_MM / 3.0))
    px, ok = f_lf(cal, xc, yc, theta, 0.0)
    assert ok and np.array_equal(px, truth[3, 5] + [0, 3])
    # Angles beyond half a lens pitch would use the neighbour's lens: discarded.
    px, ok = f_lf(cal, np.array([xc, xc]), yc, np.array([0.0, 20.0]), 0.0)
    assert ok.tolist() == [True, False] and px[1].tolist() == [-1, -1]
    # Unusable lens.
    xd = ((ORIGIN[0] + PITCH_PX * 2) - 2.0) * PIXEL_MM
    yd = ((ORIGIN[1] + PITCH_PX * 2) - 1.0) * PIXEL_MM
    assert not f_lf(cal, xd, yd, 0.0, 0.0)[1]


def test_validation():
    z = np.zeros((4, 4), dtype=np.int32)
    ok = np.zeros((4, 4), dtype=bool)
    x = np.arange(4.0)
    kw = dict(lens_grid=(2, 2), lens_pitch_px=4.0, f_ml_mm=3.0, display_shape=(8, 8))
    with pytest.raises(ValueError, match="need >= 3"):
        assign_central_pixels(z, z, ok, x, x, **kw)
    with pytest.raises(ValueError, match="x_mm"):
        assign_central_pixels(z, z, ok, x[:3], x, **kw)
    with pytest.raises(ValueError, match="integer"):
        assign_central_pixels(z.astype(float), z, ok, x, x, **kw)
    with pytest.raises(ValueError, match="lens_pitch_px"):
        assign_central_pixels(z, z, ok, x, x, **{**kw, "lens_pitch_px": 0.5})

"""Central-pixel assignment (Fig. 3.4) and f_LF (Eq. 3.6) on a synthetic generator view."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.lfg_calibration import LfgCalibration, assign_central_pixels, f_lf

PITCH_PX = 10.37  # not an integer multiple: some lenses get several or no central pixels
PIXEL_MM = 0.05
GRID = (9, 11)
DISPLAY = (100, 120)  # (V, U)
OFFSET_PX = (0.8, -1.3)  # array offset from its design position (u, v)


def _lens_centre(r, c, rotation_deg):
    th = np.radians(rotation_deg)
    au = (c + 0.5 - GRID[1] / 2) * PITCH_PX
    av = (r + 0.5 - GRID[0] / 2) * PITCH_PX
    cu = (DISPLAY[1] - 1) / 2 + OFFSET_PX[0] + np.cos(th) * au - np.sin(th) * av
    cv = (DISPLAY[0] - 1) / 2 + OFFSET_PX[1] + np.sin(th) * au + np.cos(th) * av
    return cu, cv


def _world(u, v):
    """Camera world mm of display position (u, v) (the camera sees the display head-on)."""
    return (u - 3.0) * PIXEL_MM, (v - 2.0) * PIXEL_MM


def _synthetic_view(rotation_deg: float, rng, *, drop=()):
    """Decoded (u, v) per camera pixel as a telecentric camera would see the generator;
    the lens array is rotated by ``rotation_deg`` against the display."""
    h, w = 150, 180
    x_mm = np.linspace(-0.1, 6.2, w)
    y_mm = np.linspace(-0.1, 5.2, h)
    xx, yy = np.meshgrid(x_mm, y_mm)
    du = xx / PIXEL_MM + 3.0
    dv = yy / PIXEL_MM + 2.0
    rr, cc = np.mgrid[0 : GRID[0], 0 : GRID[1]]
    lcu, lcv = _lens_centre(rr, cc, rotation_deg)
    # nearest lens centre = the lens whose aperture the camera pixel looks through
    d2 = (du[..., None] - lcu.ravel()) ** 2 + (dv[..., None] - lcv.ravel()) ** 2
    lens = np.argmin(d2, axis=-1)
    r = np.sqrt(np.take_along_axis(d2, lens[..., None], -1)[..., 0])
    valid = r < 0.42 * PITCH_PX  # dark gaps between round lens apertures
    truth = np.stack([np.rint(lcv), np.rint(lcu)], axis=-1).astype(int)
    for ij in drop:
        truth[ij] = -1
    t_flat = truth.reshape(-1, 2)[lens]
    ok = valid & (t_flat[..., 0] >= 0)
    u = np.where(ok, t_flat[..., 1], -1)
    v = np.where(ok, t_flat[..., 0], -1)
    # A dimmer second candidate in the outer ring of some lenses (focus spot
    # straddling two display pixels, Fig. 3.4).
    weight = np.where(ok, 100.0, 0.0)
    ring = ok & (r > 0.3 * PITCH_PX) & (rng.uniform(size=ok.shape) < 0.5)
    u = np.where(ring, u + 1, u)
    weight = np.where(ring, 40.0, weight)
    return u.astype(np.int32), v.astype(np.int32), ok, x_mm, y_mm, weight, truth


def _calibrated(view_rotation_deg: float, *, drop=(), **options):
    """The calibration of the synthetic view (seeded) and the view's true central pixels."""
    u, v, valid, x, y, weight, truth = _synthetic_view(view_rotation_deg,
                                                       np.random.default_rng(0), drop=drop)
    cal = assign_central_pixels(u, v, valid, x, y, lens_grid=GRID, lens_pitch_px=PITCH_PX,
                                f_ml_mm=3.0, display_shape=DISPLAY, weight=weight, **options)
    return cal, truth


@pytest.mark.parametrize("rotation_deg", [0.0, 1.5, -3.0])
def test_recovers_central_pixels_with_rotation(rotation_deg):
    drop = {(0, 3), (4, 4), (8, 10)}
    cal, truth = _calibrated(rotation_deg, drop=drop)
    have = truth[..., 0] >= 0
    hit = np.all(cal.central_pixels == truth, axis=-1) & have
    assert hit.sum() >= 0.99 * have.sum()
    assert set(cal.unusable_lenses) == drop
    assert cal.candidates[have].max() >= 2  # several candidates were seen and resolved
    assert cal.display_pixel_mm == pytest.approx(PIXEL_MM, rel=0.02)
    assert cal.lens_rotation_deg == pytest.approx(rotation_deg, abs=0.1)
    centres = cal.lens_centers_px()
    assert np.abs(centres[have] - truth[have]).max() < 1.5  # truth is rounded to pixels


def test_given_lens_origin_and_serialisation():
    cal, truth = _calibrated(0.0, rotation_deg=0.0)
    assert np.array_equal(cal.central_pixels, truth)
    back = LfgCalibration.from_dict(cal.to_dict())
    assert np.array_equal(back.central_pixels, cal.central_pixels)
    assert np.allclose(back.world_to_display, cal.world_to_display)
    with pytest.raises(ValueError, match="calibration record"):
        LfgCalibration.from_dict({"usable": []})


def test_f_lf_central_pixel_plus_angle_offset():
    cal, truth = _calibrated(0.0, drop={(2, 2)})
    xc, yc = _world(*_lens_centre(3, 5, 0.0))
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
    xd, yd = _world(*_lens_centre(2, 2, 0.0))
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

"""Lens metrology from a mean-deflection field (pipeline.optics, issue 24).

Synthetic fields with known power, decentration, prism and aberration; synthetic
deflection maps binned from rays of a uniform-disk beam (the simulator's beam model) —
no renders, so the numbers are exact and fast.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline import optics


def _grid(n: int = 64, half: float = 12.0) -> tuple[np.ndarray, np.ndarray]:
    x = -half + (np.arange(n) + 0.5) * 2 * half / n
    return x, x.copy()


def _field(x: np.ndarray, y: np.ndarray, f: float, dec: tuple[float, float] = (0.0, 0.0),
           prism: tuple[float, float] = (0.0, 0.0), sa: float = 0.0) -> np.ndarray:
    """tan α = −(r − r₀)/f · (1 + sa·|r − r₀|²) + prism, r₀ the optical centre."""
    xx, yy = np.meshgrid(x, y)
    dx, dy = xx - dec[0], yy - dec[1]
    g = (1 + sa * (dx * dx + dy * dy)) / f
    return np.stack([-dx * g + prism[0], -dy * g + prism[1]], axis=-1)


def _disk_map(w_of, x, y, f, n_bins=9, max_deg=20.0, beam_d=0.3, rays=64, seed=0):
    """Bin rays of a uniform disk beam (sunflower pattern) through the field ``w_of``."""
    t = math.tan(math.radians(max_deg))
    k = np.arange(rays) + 0.5
    rr, th = np.sqrt(k / rays) * beam_d / 2, k * math.pi * (3 - math.sqrt(5))
    ox, oy = rr * np.cos(th), rr * np.sin(th)
    xx, yy = np.meshgrid(x, y)
    wx, wy = w_of(xx[..., None] + ox, yy[..., None] + oy)
    bx = np.clip(((wx + t) / (2 * t) * n_bins).astype(int), 0, n_bins - 1)
    by = np.clip(((wy + t) / (2 * t) * n_bins).astype(int), 0, n_bins - 1)
    dm = np.zeros((y.size, x.size, n_bins, n_bins))
    m, n = np.indices(xx.shape)
    for r in range(rays):
        np.add.at(dm, (m, n, by[..., r], bx[..., r]), 1.0)
    rng = np.random.default_rng(seed)
    return rng.poisson(dm * 4000 / rays).astype(np.uint16)


def test_thick_lens_efl_matches_the_lensmaker_formula():
    # LB1471 (Thorlabs: EFL 50.0 mm at 633 nm): R ±50.6, tc 5.24, N-BK7 1.51509
    assert optics.thick_lens_efl(50.6, -50.6, 5.24, 1.51509) == pytest.approx(50.0, abs=0.15)
    assert optics.thick_lens_efl(None, None, 3.0, 1.5) == math.inf
    # plano-convex: f = R / (n − 1) whatever the thickness
    assert optics.thick_lens_efl(None, -40.0, 6.0, 1.6) == pytest.approx(40 / 0.6)


@pytest.mark.parametrize("f", [25.0, 32.8, -60.0, 120.0])
def test_fit_recovers_focal_length_decentration_and_prism(f):
    x, y = _grid()
    rng = np.random.default_rng(1)
    w = _field(x, y, f, dec=(0.4, -0.25), prism=(0.0, 0.0), sa=2e-4)
    w += rng.normal(0, 2e-4, w.shape)
    xx, yy = np.meshgrid(x, y)
    mask = xx ** 2 + yy ** 2 < 9 ** 2
    fit = optics.fit_lens(w, x, y, mask, centre_mm=(0.0, 0.0), degree=5)
    assert fit.focal_mm == pytest.approx(f, rel=1e-3)
    assert fit.decenter_mm == pytest.approx((0.4, -0.25), abs=5e-3)
    assert 0 < fit.focal_sigma_mm < 0.1 * abs(f) / 100
    assert fit.residual_rms_mrad == pytest.approx(0.2, rel=0.2)  # per component
    assert fit.content()["decenter_mm"] == [round(v, 4) for v in fit.decenter_mm]


def test_fit_reports_a_prism_as_tilt_and_rejects_a_defect():
    x, y = _grid()
    w = _field(x, y, 40.0, prism=(0.01, -0.02))
    xx, yy = np.meshgrid(x, y)
    mask = xx ** 2 + yy ** 2 < 9 ** 2
    w_bad = w.copy()
    w_bad[(xx - 3) ** 2 + (yy - 2) ** 2 < 1.0] += 0.05  # a shape defect bends beams
    clean = optics.fit_lens(w_bad, x, y, mask, centre_mm=(0.0, 0.0), degree=3)
    plain = optics.fit_lens(w_bad, x, y, mask, centre_mm=(0.0, 0.0), degree=3, max_iter=1)
    assert clean.tilt_deg == pytest.approx((math.degrees(math.atan(0.01)),
                                            math.degrees(math.atan(-0.02))), abs=1e-3)
    assert clean.focal_mm == pytest.approx(40.0, rel=1e-4)
    assert abs(plain.focal_mm - 40.0) > 10 * abs(clean.focal_mm - 40.0)  # robustness matters
    # the prism moves the undeviated beam: decentration = f·p
    assert clean.decenter_mm == pytest.approx((0.4, -0.8), abs=1e-3)


def test_fit_needs_samples_and_checks_shapes():
    x, y = _grid(16)
    w = _field(x, y, 30.0)
    with pytest.raises(ValueError, match="at least"):
        optics.fit_lens(w, x, y, np.zeros((16, 16), bool))
    with pytest.raises(ValueError, match="match"):
        optics.fit_lens(w, x[:-1], y, np.ones((16, 16), bool))
    with pytest.raises(ValueError, match="degree"):
        optics.fit_lens(w, x, y, np.ones((16, 16), bool), degree=9)


def test_curl_free_fit_agrees_on_a_gradient_field():
    x, y = _grid(48)
    w = _field(x, y, 35.0, dec=(0.2, 0.1), sa=1e-4)
    xx, yy = np.meshgrid(x, y)
    pts = optics._points_from_grid(w, x, y, xx ** 2 + yy ** 2 < 80)
    a = optics.fit_lens_points(pts, centre_mm=(0, 0), degree=3)
    b = optics.fit_lens_points(pts, centre_mm=(0, 0), degree=3, curl_free=True)
    assert b.focal_mm == pytest.approx(a.focal_mm, rel=1e-4)
    assert b.decenter_mm == pytest.approx(a.decenter_mm, abs=1e-3)


@pytest.mark.parametrize("f", [30.0, 45.0])
def test_split_beams_beat_centroids_on_a_coarse_detector(f):
    """9 bins over ±20°: a beam's centroid is its bin's centre; the split beams are exact."""
    x, y = _grid(64)

    def w_of(px, py):
        g = (1 + 1e-4 * (px ** 2 + py ** 2)) / f
        return -px * g, -py * g

    dm = _disk_map(w_of, x, y, f)
    xx, yy = np.meshgrid(x, y)
    mask = xx ** 2 + yy ** 2 < 9 ** 2
    w, power, spread = optics.beam_moments(dm, 20.0)
    assert power.shape == (64, 64) and np.all(np.isfinite(spread[mask]))
    centroid = optics.fit_lens(w, x, y, mask, centre_mm=(0, 0), degree=3)
    rough = optics.fit_lens_points(optics.bin_crossings(dm, 20.0, x, y, mask),
                                   centre_mm=(0, 0), degree=3)
    exact = rough
    for _ in range(2):
        exact = optics.fit_lens_points(
            optics.beam_edge_samples(dm, 20.0, x, y, mask, 0.3, 1 / exact.focal_mm),
            centre_mm=(0, 0), degree=3)
    err = {k: abs(v.focal_mm / f - 1) for k, v in
           {"centroid": centroid, "crossings": rough, "split": exact}.items()}
    assert err["split"] < 0.003, err
    assert err["split"] < err["centroid"], err


def test_beam_scatter_and_misdirected():
    dm = np.zeros((2, 2, 9, 9))
    dm[0, 0, 4, 4] = 100  # one bin
    dm[0, 1, 4:6, 3:5] = 25  # split by two edges: still one beam
    dm[1, 0] = 1.0  # fanned over every bin
    dm[1, 1, 4, 7] = 100  # bent far from the expected centre
    sc = optics.beam_scatter(dm)
    assert sc[0, 0] == 0 and sc[0, 1] == 0 and sc[1, 0] > 0.9
    mis = optics.misdirected(dm, 20.0, np.zeros((2, 2, 2)), 0.02)
    assert mis[0, 0] == 0 and mis[1, 1] == 1.0 and 0.5 < mis[1, 0] < 1


def test_power_map_shows_the_local_power():
    x, y = _grid(48)
    w = _field(x, y, 50.0)
    fit = optics.fit_lens(w, x, y, np.ones((48, 48), bool), degree=1)
    power, res = optics.power_map(w, x, y, fit)
    assert np.allclose(power[5:-5, 5:-5], 20.0, atol=1e-3)
    assert float(np.nanmax(res)) < 1e-6

"""Schlieren deflection-map assembly: per-angle and Hadamard-multiplexed, reciprocity mirror."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import multiplex as mx
from pipeline import schlieren as sch


def _images_for_deflection(defl_bin, flat, j_n, k_n):
    """Image under illumination tangent (t_j, t_k) is lit where the part deflects by -t."""
    h, w = defl_bin.shape[:2]
    g = np.zeros((j_n, k_n, h, w))
    for m in range(h):
        for n in range(w):
            jd, kd = defl_bin[m, n]
            g[j_n - 1 - jd, k_n - 1 - kd, m, n] = flat
    return g


def test_tangent_bins_are_uniform_and_centred():
    t = sch.angle_bin_tangents(5, 45.0)
    assert np.allclose(t, [-0.8, -0.4, 0.0, 0.4, 0.8])


def _optics(focal_length_mm: float) -> sch.Collimator:
    return sch.Collimator(focal_length_mm, 0.5, (50.0, 40.0), (100, 100))


def test_illumination_pixels_follow_minus_f_tan():
    px = sch.illumination_pixels((3, 5), 10.0, _optics(100.0))
    t = sch.angle_bin_tangents(5, 10.0)
    assert np.array_equal(px[1, :, 1], np.rint(50 - 100 * t / 0.5).astype(int))
    assert np.all(px[1, 2] == [40, 50])
    with pytest.raises(ValueError, match="lower max_angle_deg"):
        sch.illumination_pixels((3, 3), 40.0, _optics(100.0))
    with pytest.raises(ValueError, match="fewer bins"):
        sch.illumination_pixels((3, 41), 1.0, _optics(10.0))
    with pytest.raises(ValueError, match="must be positive"):
        _optics(0.0)


def test_map_is_mirrored_back_to_the_scanner_convention():
    rng = np.random.default_rng(0)
    j_n, k_n, h, w = 5, 7, 6, 8
    defl = np.stack([rng.integers(0, j_n, (h, w)), rng.integers(0, k_n, (h, w))], axis=-1)
    g = _images_for_deflection(defl, 200.0, j_n, k_n) + 10.0
    a = sch.deflection_map(g, dark=10.0, flat=200.0)
    assert a.shape == (h, w, j_n, k_n) and a.dtype == np.float32
    expect = np.zeros((h, w, j_n, k_n))
    for m in range(h):
        for n in range(w):
            expect[m, n, defl[m, n, 0], defl[m, n, 1]] = 1.0
    assert np.allclose(a, expect)
    raw = sch.deflection_map(g, dark=10.0, flat=200.0, mirror=False)
    assert np.allclose(raw, expect[:, :, ::-1, ::-1])


@pytest.mark.parametrize("ordering", ["natural", "sequency"])
def test_multiplexed_map_equals_single_angle_map(ordering):
    rng = np.random.default_rng(0)
    j_n, k_n, h, w = 3, 5, 6, 8
    defl = np.stack([rng.integers(0, j_n, (h, w)), rng.integers(0, k_n, (h, w))], axis=-1)
    single = _images_for_deflection(defl, 100.0, j_n, k_n)
    pats = mx.multiplex_patterns(j_n * k_n, ordering=ordering).astype(float)
    meas = np.tensordot(pats, single.reshape(j_n * k_n, h, w), axes=1) + 5.0
    a_mux = sch.deflection_map_multiplexed(meas, (j_n, k_n), dark=5.0, flat=100.0,
                                           ordering=ordering)
    a_one = sch.deflection_map(single, flat=100.0)
    assert np.allclose(a_mux, a_one, atol=1e-4)


def test_validation():
    with pytest.raises(ValueError, match=r"\(J, K, H, W\)"):
        sch.deflection_map(np.zeros((3, 4, 4)))
    with pytest.raises(ValueError, match="flat"):
        sch.deflection_map(np.zeros((3, 3, 4, 4)), flat=0.0)
    with pytest.raises(ValueError, match="multiplexed images"):
        sch.deflection_map_multiplexed(np.zeros((4, 4, 4)), (3, 3))
    with pytest.raises(ValueError, match="max_angle_deg"):
        sch.angle_bin_tangents(3, 95.0)


def test_illumination_bins_cover_each_bin_whole():
    labels = sch.illumination_bins((3, 5), 10.0, _optics(100.0))
    assert labels.shape == (100, 100)
    # Every bin has a block of pixels; the centre bin holds the axis pixel.
    counts = np.bincount(labels[labels >= 0], minlength=15)
    assert counts.min() > 100 and labels[40, 50] == 1 * 5 + 2
    # The tangent -δ/f of every lit pixel lies inside its bin.
    t = np.tan(np.radians(10.0))
    edges = np.linspace(-t, t, 6)
    v, u = np.nonzero(labels >= 0)
    tu = -(u - 50.0) * 0.5 / 100.0
    k = labels[v, u] % 5
    assert np.all((tu >= edges[k]) & (tu < edges[k + 1]))
    with pytest.raises(ValueError, match="lower max_angle_deg"):
        sch.illumination_bins((3, 3), 40.0, _optics(100.0))

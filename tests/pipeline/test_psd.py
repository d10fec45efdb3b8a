"""pipeline.psd.jacobian_frobenius: Sobel gain, localisation, validation (Eq. 6.21-6.25)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.psd import SOBEL_GAIN, jacobian_frobenius


def test_linear_ramp_gives_sobel_gain_times_slope():
    M, N = 12, 15
    m, n = np.mgrid[0:M, 0:N].astype(np.float64)
    w = np.zeros((M, N, 2))
    w[..., 0] = 0.02 * n + 0.01 * m  # x-tangent ramps along both axes
    w[..., 1] = -0.03 * m  # y-tangent ramps along rows
    got = jacobian_frobenius(w)
    expected = SOBEL_GAIN * np.sqrt(0.02**2 + 0.01**2 + 0.03**2)
    np.testing.assert_allclose(got[1:-1, 1:-1], expected, rtol=1e-6)
    assert not got[0].any() and not got[-1].any() and not got[:, 0].any() and not got[:, -1].any()
    assert got.dtype == np.float32 and got.shape == (M, N)


def test_constant_field_gives_zero():
    w = np.full((8, 9, 2), 0.3, np.float32)
    assert not jacobian_frobenius(w).any()


@pytest.mark.parametrize("axis", [0, 1])
def test_step_edge_is_localised(axis):
    # A step of height 0.1 in w_y between index 9 and 10 along one axis: the
    # response is 4 * 0.1 on the two positions either side of the step
    # ([1, 2, 1] smoothing of a constant = 4, central difference = step) and 0
    # two positions away.
    w = np.zeros((20, 20, 2), np.float32)
    if axis == 0:
        w[10:, :, 1] = 0.1
        profile = jacobian_frobenius(w)[:, 10]
    else:
        w[:, 10:, 1] = 0.1
        profile = jacobian_frobenius(w)[10, :]
    np.testing.assert_allclose(profile[9:11], 0.4, rtol=1e-6)
    assert np.all(profile[:8] == 0) and np.all(profile[12:] == 0)
    assert set(np.flatnonzero(profile)) == {9, 10}


def test_dtypes_agree():
    rng = np.random.default_rng(0)
    w = rng.normal(0, 0.05, (30, 40, 2))
    ref = jacobian_frobenius(w)
    np.testing.assert_allclose(jacobian_frobenius(w.astype(np.float32)), ref, rtol=1e-5, atol=1e-7)
    counts = (rng.random((30, 40, 2)) * 1000).astype(np.int32)
    np.testing.assert_allclose(
        jacobian_frobenius(counts), jacobian_frobenius(counts.astype(np.float64)), rtol=1e-6
    )


def test_small_images_are_border_only():
    assert not jacobian_frobenius(np.ones((2, 7, 2))).any()


def test_validation():
    with pytest.raises(ValueError, match=r"\(M, N, 2\)"):
        jacobian_frobenius(np.zeros((5, 5, 3)))
    with pytest.raises(ValueError, match="3 dimensions"):
        jacobian_frobenius(np.zeros((5, 5)))
    bad = np.zeros((5, 5, 2))
    bad[2, 2, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        jacobian_frobenius(bad)
    with pytest.raises(ValueError, match="dtype"):
        jacobian_frobenius(np.zeros((5, 5, 2), complex))

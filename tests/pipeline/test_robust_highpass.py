"""pipeline.robust.highpass_sigma: the sample-to-sample noise of an image, blind to its
slowly varying content and to local outliers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.robust import highpass_sigma


def test_noise_level_is_measured_under_slow_structure():
    rng = np.random.default_rng(1)
    yy, xx = np.mgrid[0:96, 0:96].astype(float)
    slow = 3.0 * np.sin(xx / 15.0) + 0.05 * (xx + yy) + 2.0 * np.exp(-((xx - 40) ** 2) / 400)
    for sigma in (0.1, 0.4):
        assert highpass_sigma(slow + rng.normal(0, sigma, slow.shape)) == pytest.approx(
            sigma, rel=0.08)
    # the structure alone has (almost) no high-pass content: a plane is cancelled exactly
    assert highpass_sigma(0.05 * (xx + yy)) == pytest.approx(0.0, abs=1e-9)
    assert highpass_sigma(slow) < 0.01


def test_local_outliers_and_the_mask():
    rng = np.random.default_rng(2)
    img = rng.normal(0, 0.2, (64, 64))
    img[10:14, 10:14] += 50.0  # a defect
    assert highpass_sigma(img) == pytest.approx(0.2, rel=0.1)
    mask = np.zeros((64, 64), bool)
    mask[:, 32:] = True
    img[:, :32] += rng.normal(0, 5.0, (64, 32))  # outside the mask: not seen
    assert highpass_sigma(img, mask) == pytest.approx(0.2, rel=0.1)
    assert math.isnan(highpass_sigma(img, np.zeros((64, 64), bool)))
    with pytest.raises(ValueError, match="differ in shape"):
        highpass_sigma(img, mask[:10])

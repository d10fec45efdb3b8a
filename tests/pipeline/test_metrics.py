"""pipeline.metrics: CNR (Eq. 6.19), background rings, Rose criterion, object matching."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.metrics import (
    ROSE_CNR,
    background_ring,
    cnr,
    cnr_of_defects,
    match_detections,
    meets_rose_criterion,
)


def disk(shape, center, radius) -> np.ndarray:
    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]]
    return (yy - center[0]) ** 2 + (xx - center[1]) ** 2 <= radius**2


def test_cnr_matches_eq_6_19_by_hand():
    rng = np.random.default_rng(0)
    img = rng.normal(10.0, 2.0, (40, 40))
    d = disk(img.shape, (20, 20), 3)
    img[d] += 30.0
    img[20, 20] = 70.0
    bg = background_ring(d)
    expected = abs(70.0 - img[bg].mean()) / img[bg].std(ddof=1)
    assert cnr(img, d, bg) == pytest.approx(expected, rel=1e-12)
    assert cnr(img, d, bg) > ROSE_CNR
    # A dark (absorbing) defect: the contrast is absolute.
    dark = np.full((10, 10), 5.0)
    dark[::2] += 1.0
    dd = np.zeros((10, 10), bool)
    dd[5, 5] = True
    dark[5, 5] = -20.0
    assert cnr(dark, dd, ~dd) > 0


def test_cnr_flat_background_and_validation():
    img = np.zeros((5, 5))
    d = np.zeros((5, 5), bool)
    d[2, 2] = True
    assert cnr(img, d, ~d) == 0.0
    img[2, 2] = 1.0
    assert cnr(img, d, ~d) == float("inf")
    with pytest.raises(ValueError, match="empty"):
        cnr(img, np.zeros((5, 5), bool), ~d)
    with pytest.raises(ValueError, match="at least 2"):
        cnr(img, d, np.zeros((5, 5), bool))
    with pytest.raises(ValueError, match="overlap"):
        cnr(img, d, np.ones((5, 5), bool))
    with pytest.raises(ValueError, match="shape"):
        cnr(img, d, np.ones((4, 5), bool))
    nan_img = img.copy()
    nan_img[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        cnr(nan_img, d, ~d)


def test_rose_criterion():
    assert meets_rose_criterion(5.0) and not meets_rose_criterion(4.99)
    assert meets_rose_criterion(3.0, threshold=2.5)


def test_background_ring_excludes_defect_gap_others_and_outside():
    shape = (60, 60)
    d = disk(shape, (30, 30), 4)
    other = disk(shape, (30, 42), 3)
    part = disk(shape, (30, 30), 25)
    part[:, :26] = False  # the part ends left of the defect: no ring pixels there
    ring = background_ring(d, gap_px=2, width_px=6, valid_mask=part, exclude_mask=other)
    assert ring.any()
    assert not (ring & d).any()
    assert not (ring & ~part).any()
    # gap: nothing within 2 px of the defect or of the other defect
    yy, xx = np.nonzero(ring)
    assert np.all(np.hypot(yy - 30, xx - 30) > 4 + 1.5)
    assert np.all(np.hypot(yy - 30, xx - 42) > 3 + 1.5)
    assert np.all(np.hypot(yy - 30, xx - 30) <= 4 + 2 + 6 + 1)


def test_background_ring_grows_then_refuses():
    shape = (80, 80)
    d = disk(shape, (40, 40), 2)
    valid = ~disk(shape, (40, 40), 12)  # everything near the defect is excluded
    ring = background_ring(d, width_px=4, valid_mask=valid | d, min_pixels=50)
    assert np.count_nonzero(ring) >= 50
    with pytest.raises(ValueError, match="usable pixel"):
        background_ring(d, valid_mask=np.zeros(shape, bool) | d, max_width_px=10)
    with pytest.raises(ValueError, match="empty"):
        background_ring(np.zeros(shape, bool))


def test_cnr_of_defects_uses_own_rings():
    rng = np.random.default_rng(0)
    img = rng.normal(0.0, 1.0, (64, 64))
    a = disk(img.shape, (20, 20), 3)
    b = disk(img.shape, (20, 29), 3)  # close to a: a's ring must not include b
    img[a] += 12.0
    img[b] += 40.0
    hidden = disk(img.shape, (50, 50), 2)
    valid = ~disk(img.shape, (50, 50), 5)
    values = cnr_of_defects(img, [a, b, hidden], valid_mask=valid)
    assert 8 < values[0] < 25  # would drop sharply if b's 40 leaked into a's background
    assert values[1] > values[0]
    assert np.isnan(values[2])


def test_match_detections_recall_and_false_detections():
    shape = (50, 50)
    truth = [disk(shape, (10, 10), 2), disk(shape, (30, 30), 3), disk(shape, (40, 10), 2)]
    det = disk(shape, (10, 14), 1) | disk(shape, (30, 30), 2) | disk(shape, (5, 45), 2)
    result = match_detections(det, truth, tolerance_px=1)
    assert result.detected == (True, True, False)
    assert result.recall == pytest.approx(2 / 3)
    assert result.false_detections == 1
    assert result.n_detections == 3
    assert result.to_dict()["recall"] == pytest.approx(2 / 3)
    # With no tolerance the first detection (one pixel away) no longer touches.
    strict = match_detections(det, truth, tolerance_px=0)
    assert strict.detected == (False, True, False)
    assert strict.false_detections == 2
    # Label images are accepted as they are.
    labels = np.zeros(shape, np.int32)
    labels[disk(shape, (30, 30), 2)] = 7
    only = match_detections(labels, truth)
    assert only.matched_labels == ((), (7,), ())
    assert match_detections(np.zeros(shape, bool), []).recall == 1.0
    with pytest.raises(ValueError, match="dtype"):
        match_detections(np.zeros(shape), truth)

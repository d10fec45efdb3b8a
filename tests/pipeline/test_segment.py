"""pipeline.segment: thresholds, part outline and masks, defects on synthetic blobs."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.segment import (
    align_to_part,
    compute_threshold,
    design_feature_mask,
    edge_band,
    find_defects,
    find_part,
    inspection_mask,
    reference_statistics,
    threshold_mad,
    threshold_sigma,
)

H, W = 80, 100
X_MM = np.arange(W) * 0.05 - 2.5  # 50 µm pitch
Y_MM = np.arange(H) * 0.04 + 1.0  # 40 µm pitch


def disk(center, radius, shape=(H, W)) -> np.ndarray:
    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]]
    return (yy - center[0]) ** 2 + (xx - center[1]) ** 2 <= radius**2


def scene(shift=(0, 0), seed=0):
    """A round part with a ring-shaped design feature, noise, and two blobs."""
    rng = np.random.default_rng(seed)
    cy, cx = 40 + shift[0], 50 + shift[1]
    part = disk((cy, cx), 30)
    score = rng.normal(1.0, 0.1, (H, W)) * part
    feature = disk((cy, cx), 12) & ~disk((cy, cx), 10)
    score[feature] += 3.0
    outline = part & ~disk((cy, cx), 28)
    score[outline] += 5.0  # the outline is an intense edge
    return score.astype(np.float32), part, feature


def test_find_defects_on_known_blobs():
    score, part, _ = scene()
    a = disk((30, 35), 2)
    b = np.zeros((H, W), bool)
    b[60:62, 45:53] = True  # a 2 x 8 scratch
    score[a] = 9.0
    score[b] = 6.0
    score[30, 35] = 12.0
    inspect = inspection_mask(
        part, edge_margin_px=3, exclude=disk((40, 50), 13) & ~disk((40, 50), 9)
    )
    seg = find_defects(score, 4.0, mask=inspect, x_mm=X_MM, y_mm=Y_MM)
    assert len(seg.defects) == 2
    first, second = seg.defects
    assert first.peak_score == pytest.approx(12.0) and first.peak_px == (30, 35)
    assert first.area_px == int(a.sum())
    assert first.centroid_px == pytest.approx((30.0, 35.0))
    assert first.center_mm == pytest.approx((X_MM[35], Y_MM[30]))
    assert first.area_mm2 == pytest.approx(a.sum() * 0.05 * 0.04)
    assert first.grade_mm == pytest.approx(np.sqrt(first.area_mm2))
    assert second.bbox_px == (60, 45, 62, 53)
    assert second.area_px == 16
    assert second.length_mm == pytest.approx(7 * 0.05 + 0.05, rel=1e-5)
    assert second.width_mm == pytest.approx(second.area_mm2 / second.length_mm)
    assert set(np.unique(seg.labels)) == {0, 1, 2}
    assert np.array_equal(seg.labels == 1, a)
    d = seg.to_dict()
    assert d["threshold"] == 4.0 and d["defects"][0]["bbox_px"] == [28, 33, 33, 38]


def test_masks_are_honoured():
    score, part, _ = scene()
    # Without masks the outline and the design feature light up.
    assert len(find_defects(score, 2.5).defects) >= 2
    inspect = inspection_mask(part, edge_margin_px=3, exclude=design_feature_mask(score, mask=part))
    assert find_defects(score, 2.5, mask=inspect).defects == ()
    hot = np.zeros((H, W), bool)
    hot[40, 40] = True
    score[hot] = 50.0
    masked = find_defects(score, 2.5, mask=inspect & ~hot)
    assert masked.defects == () and not masked.labels.any()


def test_min_area_and_connectivity():
    s = np.zeros((10, 10))
    s[2, 2] = s[3, 3] = 5.0  # diagonal neighbours
    s[7, 7] = 5.0
    assert len(find_defects(s, 1.0).defects) == 2
    assert len(find_defects(s, 1.0, connectivity=4).defects) == 3
    assert len(find_defects(s, 1.0, min_area_px=2).defects) == 1


def test_per_pixel_threshold_image():
    s = np.ones((10, 10))
    thr = np.full((10, 10), 2.0)
    thr[:, 5:] = 0.5  # only the right half is "hot"
    seg = find_defects(s, thr)
    assert len(seg.defects) == 1 and seg.defects[0].bbox_px == (0, 5, 10, 10)


def test_reference_statistics_and_sigma_thresholds():
    refs = np.stack([scene(seed=s)[0] for s in range(6)])
    stats = reference_statistics(refs)
    assert stats.count == 6
    np.testing.assert_allclose(stats.mean, refs.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(stats.std, refs.std(0, ddof=1), rtol=1e-4, atol=1e-6)
    per_pixel = threshold_sigma(stats, 4.0)
    assert per_pixel.shape == (H, W)
    np.testing.assert_allclose(per_pixel, stats.mean + 4 * stats.std, rtol=1e-6)
    part = scene()[1]
    glob = threshold_sigma(stats, 4.0, per_pixel=False, mask=part)
    expected = stats.mean[part].mean() + 4 * np.sqrt(np.mean(stats.std[part].astype(float) ** 2))
    assert glob == pytest.approx(expected, rel=1e-5)
    # Per-pixel thresholds follow the design feature: a new defect-free part
    # gives no detections although the feature is far above the global level.
    fresh, part, _ = scene(seed=99)
    assert find_defects(fresh, per_pixel, mask=part, min_area_px=3).defects == ()
    assert compute_threshold(fresh, "sigma", k=4.0, reference=stats) is not None
    with pytest.raises(ValueError, match="at least 2"):
        reference_statistics(refs[:1])
    with pytest.raises(ValueError, match="needs reference statistics"):
        compute_threshold(fresh, "sigma")
    with pytest.raises(ValueError, match="same acquisition"):
        compute_threshold(fresh[:10], "sigma", reference=stats)


def test_mad_threshold_is_robust_to_defects():
    rng = np.random.default_rng(0)
    s = rng.normal(10.0, 2.0, (200, 200))
    clean = threshold_mad(s, 5.0)
    assert clean == pytest.approx(10.0 + 5 * 2.0, rel=0.03)
    s[:10, :10] = 1000.0  # 0.25 % of the pixels are a huge defect
    assert threshold_mad(s, 5.0) == pytest.approx(clean, rel=0.01)
    assert threshold_mad(s, 5.0, mask=np.zeros(s.shape, bool)) == float("inf")
    assert compute_threshold(s, "mad", k=5.0) == threshold_mad(s, 5.0)
    assert compute_threshold(s, "fixed", value=3.0, floor=4.0) == 4.0
    with pytest.raises(ValueError, match="strategy must be"):
        compute_threshold(s, "otsu")
    with pytest.raises(ValueError, match="finite value"):
        compute_threshold(s, "fixed")


def test_shifted_part_gets_its_own_mask():
    ref_score, ref_part_mask, feature = scene()
    ref_part = find_part(ref_part_mask.astype(np.float32) * 3 + 1)
    assert np.array_equal(ref_part.mask, ref_part_mask)
    assert ref_part.centroid_px == pytest.approx((40.0, 50.0))
    taught = design_feature_mask(ref_score, mask=ref_part.mask & ~edge_band(ref_part.mask, 3))
    assert (taught & feature).sum() >= 0.9 * feature.sum()
    shifted_score, shifted_mask, shifted_feature = scene(shift=(5, -7), seed=1)
    part = find_part(shifted_mask.astype(np.float32) * 3 + 1)
    assert part.centroid_px == pytest.approx((45.0, 43.0))
    moved = align_to_part(taught, ref_part, part)
    assert (moved & shifted_feature).sum() >= 0.9 * shifted_feature.sum()
    inspect = inspection_mask(part.mask, edge_margin_px=3, exclude=moved)
    assert find_defects(shifted_score, 2.5, mask=inspect).defects == ()
    # The reference's mask on the shifted part would leave the feature exposed.
    stale = inspection_mask(ref_part.mask, edge_margin_px=3, exclude=taught)
    assert len(find_defects(shifted_score, 2.5, mask=stale).defects) > 0


def test_find_part_polarity_and_holes():
    img = np.full((40, 40), 200.0)
    part = disk((20, 20), 12, (40, 40))
    img[part] = 40.0  # a dark part on a bright field
    img[20, 20] = 255.0  # a bright defect inside must stay part (holes filled)
    found = find_part(img)
    assert np.array_equal(found.mask, part)
    assert found.area_px == int(part.sum()) and found.bbox_px == (8, 8, 33, 33)
    assert find_part(img, polarity="dark").area_px == found.area_px
    with pytest.raises(ValueError, match="constant"):
        find_part(np.ones((5, 5)))
    with pytest.raises(ValueError, match="polarity"):
        find_part(img, polarity="grey")


def test_edge_band():
    part = disk((20, 20), 10, (40, 40))
    band = edge_band(part, 2)
    assert band.any() and not (band & ~part).any()
    assert not band[20, 20] and band[20, 30]
    assert not edge_band(part, 0).any()
    # A part cut by the image border is eroded at the border too.
    cut = np.ones((10, 10), bool)
    assert edge_band(cut, 1)[0].all()
    # A patchy mask of judgeable pixels (close_gaps): its gaps are not the outline, the
    # pixels round them stay judged.
    patchy = part.copy()
    patchy[::3, :] &= False
    patchy[18:21, 18:21] = False
    assert edge_band(patchy, 2)[20, 22]  # by default every edge of the mask is one
    band = edge_band(patchy, 2, close_gaps=True)
    assert not band[20, 22] and not band[19, 24] and band[20, 30]
    assert not (band & ~patchy).any()
    assert not (band & ~edge_band(part, 3)).any()  # only along the part's own outline


def test_validation():
    s = np.zeros((10, 10))
    with pytest.raises(ValueError, match="2-D"):
        find_defects(np.zeros((3, 3, 3)), 1.0)
    with pytest.raises(ValueError, match="NaN"):
        find_defects(np.full((3, 3), np.nan), 1.0)
    with pytest.raises(ValueError, match="shape"):
        find_defects(s, 1.0, mask=np.ones((9, 10), bool))
    with pytest.raises(ValueError, match="shape"):
        find_defects(s, np.ones((9, 10)))
    with pytest.raises(ValueError, match="x_mm"):
        find_defects(s, 1.0, x_mm=np.arange(9))
    with pytest.raises(ValueError, match="increase"):
        find_defects(s, 1.0, x_mm=np.zeros(10))
    with pytest.raises(ValueError, match="bool mask"):
        find_defects(s, 1.0, mask=np.ones((10, 10)))
    with pytest.raises(ValueError, match="dtype"):
        find_defects(s.astype(complex), 1.0)
    with pytest.raises(ValueError, match="k must be"):
        threshold_mad(s, -1.0)

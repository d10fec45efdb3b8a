"""Thresholds: the taught per-pixel σ has a floor; recipes that teach default to k·σ."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import segment
from station.inspection.decide import decide
from station.inspection.methods import Processed
from station.inspection.recipes import Recipe


def _taught(rng: np.random.Generator, shape=(40, 40), n=4):
    """Scores of ``n`` good parts: noise σ = 0.002 around 0.01, except a patch that
    happened to be identical in all of them (σ taught 0)."""
    refs = 0.01 + rng.normal(0.0, 0.002, (n, *shape))
    refs[:, 10:14, 10:14] = 0.01
    stats = segment.reference_statistics(refs.astype(np.float32))
    return {"score_mean": stats.mean, "score_std": stats.std, "score_count": np.asarray(n)}


def _good_part(rng, shape=(40, 40)) -> Processed:
    score = (0.01 + rng.normal(0.0, 0.002, shape)).astype(np.float32)
    score[11, 11] = 0.018  # 4 σ of the part's real noise, on a pixel taught still
    x = np.arange(shape[1]) * 1.0  # 1 mm pixels: any defect exceeds the 0.25 mm grade
    y = np.arange(shape[0]) * 1.0
    return Processed(score=score, x_mm=x, y_mm=y, mask=np.ones(shape, bool))


def _recipe(**threshold) -> Recipe:
    return Recipe(id="r", method="cmd", min_area_px=1, masks={"edge_margin_mm": 0.0},
                  threshold={"strategy": "sigma", "k": 6, "per_pixel": True, "dilate_px": 0,
                             **threshold},
                  tolerance="1/1×0.25")


def test_pixel_taught_still_does_not_fire_on_noise():
    rng = np.random.default_rng(0)
    taught = _taught(rng)
    part = _good_part(rng)
    d = decide(part, _recipe(), taught)
    assert d.verdict == "OK" and d.defects == []
    # Without the floor (the former behaviour) the still patch fires on the noise.
    d = decide(part, _recipe(sigma_floor_factor=0), taught)
    assert d.verdict == "NOK"
    top, left, bottom, right = d.defects[0]["bbox_px"]
    assert top <= 11 < bottom and left <= 11 < right


def test_sigma_floor_keeps_real_defects_and_absolute_floor():
    rng = np.random.default_rng(1)
    taught = _taught(rng)
    part = _good_part(rng)
    part.score[11, 11] = 0.01  # no noise spike this time
    part.score[30:32, 30:32] = 0.05  # a real defect: 20 σ
    d = decide(part, _recipe(), taught)
    assert d.verdict == "NOK" and [x["center_px"] for x in d.defects] == [[30.5, 30.5]]
    stats = segment.ReferenceStatistics(mean=taught["score_mean"], std=taught["score_std"],
                                        count=4)
    typical = segment.robust_sigma(stats)
    assert typical == pytest.approx(0.002, rel=0.25)
    thr = segment.threshold_sigma(stats, 6, sigma_floor=typical)
    assert thr[11, 11] == pytest.approx(0.01 + 6 * typical, rel=1e-5)
    assert decide(part, _recipe(sigma_floor=1.0), taught).verdict == "OK"  # σ ≥ 1: nothing
    with pytest.raises(ValueError, match="sigma_floor"):
        segment.threshold_sigma(stats, 6, sigma_floor=-1.0)


def test_recipe_that_teaches_defaults_to_taught_sigma():
    taught = Recipe(id="r", method="cmd", teach={"parts": ["lens-ok#1", "lens-ok#2"]})
    assert (taught.threshold.strategy, taught.threshold.k, taught.threshold.per_pixel) == (
        "sigma", 6.0, True)
    assert Recipe(id="r", method="cmd", teach={"n_parts": 3}).threshold.strategy == "sigma"
    assert Recipe(id="r", method="cmd").threshold.strategy == "mad"
    explicit = Recipe(id="r", method="cmd", threshold={"strategy": "mad", "k": 8},
                      teach={"n_parts": 3})
    assert explicit.threshold.strategy == "mad"
    # A stored version round-trips unchanged.
    assert Recipe(**taught.model_dump()).threshold == taught.threshold

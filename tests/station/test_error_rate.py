"""A threshold with a stated false-reject rate (issue 29, part 1): the per-sample limit
from the lot size (t prediction interval, n − 1 degrees of freedom), the number of judged
samples (Šidák) and a pooled variation image; the teach report's expected rate and the
lot size a recipe needs; k recipes keep working and are told their rate."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError
from scipy import stats

from station.inspection import error_rate as er
from station.inspection.decide import decide
from station.inspection.methods import Processed
from station.inspection.recipes import Recipe
from station.inspection.registration import TeachLot

N = 48
PITCH = 0.5
AXIS = (np.arange(N) - (N - 1) / 2) * PITCH
YY, XX = np.meshgrid(AXIS, AXIS, indexing="ij")
R = np.hypot(XX, YY)
DISC = R < 10.0
#: Each sample's own spread: larger on a ring (steep structure), as on a real lens.
SIGMA = (0.02 + 0.04 * np.exp(-((R - 6.0) ** 2) / 2.0)).astype(np.float32)


def _part(seed: int, spot: float = 0.0) -> Processed:
    rng = np.random.default_rng(seed)
    score = 1.0 + 0.5 * np.cos(R * 0.9) ** 2 + rng.normal(0.0, 1.0, (N, N)) * SIGMA
    score[DISC & (R > 9.4)] += 2.0
    if spot:
        score[20:22, 30:32] += spot
    score[~DISC] = 0.0
    return Processed(score.astype(np.float32), AXIS.copy(), AXIS.copy(), DISC.copy())


def _recipe(min_area_px: int = 2, **threshold) -> Recipe:
    return Recipe(id="r", method="cmd", masks={"edge_margin_mm": 0.6},
                  min_area_px=min_area_px, threshold={"dilate_px": 1, **threshold},
                  tolerance="1/1×0.3")


def _teach(recipe: Recipe, n: int) -> dict[str, np.ndarray]:
    lot = TeachLot(recipe)
    parts = [_part(1000 + i) for i in range(n)]
    for p in parts:
        lot.add(p)
    taught = lot.taught()
    samples = int(np.count_nonzero(parts[0].mask))
    taught.update(er.teach_report(recipe.threshold, n, samples).arrays())
    return taught


# ------------------------------------------------------------------ the formulas
def test_sidak_and_the_t_quantile_invert_each_other():
    for n, m, rate in [(8, 37_000, 1e-3), (4, 500, 0.01), (32, 10_000, 1e-4)]:
        q = er.multiplier_for_rate(rate, n, m)
        assert er.rate_for_multiplier(q, n, m) == pytest.approx(rate, rel=1e-6)
        p = er.per_sample_tail(rate, m)
        assert 1 - (1 - p) ** m == pytest.approx(rate, rel=1e-6)
        # the t quantile, not the normal one: wider for a small lot
        assert q > stats.norm.isf(p) * math.sqrt(1 + 1 / n)
    # and the t tends to the normal for a large lot
    assert er.multiplier_for_rate(1e-3, 1000, 1000) == pytest.approx(stats.norm.isf(1e-6),
                                                                     rel=0.02)


def test_the_issue_case_k_sigma_from_8_parts_over_37000_samples_rejects_most_parts():
    # k = 5 at n = 8 over ~37 000 judged samples (the issue's fine sampling): a z-score
    # reading would promise ~1 % false rejects; the prediction interval says most parts.
    assert er.rate_for_multiplier(5.0, 8, 37_000) > 0.9
    assert er.rate_for_multiplier(5.0, 1000, 37_000) < 0.02


def test_min_teach_parts_is_the_smallest_lot_meeting_the_target():
    m = 37_000
    need = er.min_teach_parts(m, rate=1e-3, max_k=8.0)
    assert need is not None and need > 8
    assert er.multiplier_for_rate(1e-3, need, m) <= 8.0 < er.multiplier_for_rate(1e-3, need - 1, m)
    need_k = er.min_teach_parts(m, rate=1e-3, k=8.0)
    assert er.rate_for_multiplier(8.0, need_k, m) <= 1e-3 \
        < er.rate_for_multiplier(8.0, need_k - 1, m)
    assert er.min_teach_parts(m, rate=1e-3, k=3.0) is None  # no lot makes k = 3 safe
    with pytest.raises(ValueError):
        er.min_teach_parts(m, rate=1e-3)
    with pytest.raises(ValueError):
        er.multiplier_for_rate(1e-3, 1, m)  # one part has no σ


def test_pooling_never_lowers_a_sigma_and_lifts_a_lucky_small_one():
    std = np.full((20, 20), 0.1, np.float32)
    std[10, 10] = 0.001  # one σ from a few values happened to come out tiny
    std[3, 3] = 0.5  # a steep one-sample ring keeps its own σ
    mask = np.ones((20, 20), bool)
    mask[0, :] = False
    pooled = er.pooled_sigma(std, mask, 2)
    assert np.all(pooled >= std)
    assert pooled[10, 10] == pytest.approx(0.1, rel=0.05)
    assert pooled[3, 3] == pytest.approx(0.5)
    assert np.array_equal(pooled[0], std[0])  # outside the mask: untouched
    assert np.array_equal(er.pooled_sigma(std, mask, 0), std)


def test_the_report_survives_the_taught_file_and_the_summary_reads_it():
    recipe = _recipe(false_reject_rate=0.01, max_k=12)
    report = er.teach_report(recipe.threshold, 8, 1200)
    back = er.TeachReport.from_taught(dict(report.arrays()))
    assert back == report
    s = er.summary(dict(report.arrays()))
    assert s["expected_false_reject_rate"] == pytest.approx(0.01, rel=1e-3)
    assert s["false_reject"]["expected_false_rejects_per_1000"] == pytest.approx(10.0, rel=1e-3)
    assert s["min_teach_parts"] is not None and s["min_teach_parts"] <= 8
    assert er.summary(None)["expected_false_reject_rate"] is None
    assert er.summary({"score_mean": np.zeros(2)})["false_reject"] is None  # older file


# ------------------------------------------------------------------ the recipe
def test_a_rate_recipe_is_a_taught_per_pixel_limit_and_k_recipes_are_unchanged():
    r = _recipe(false_reject_rate=1e-3)
    assert (r.threshold.strategy, r.threshold.per_pixel) == ("sigma", True)
    with pytest.raises(ValidationError, match="false_reject_rate"):
        _recipe(strategy="mad", per_pixel=False, false_reject_rate=1e-3)
    k = _recipe(strategy="sigma", k=8, per_pixel=True)
    # a k recipe's stored body does not gain the rate's keys (versions stay as they were)
    assert "false_reject_rate" not in k.model_dump()["threshold"]
    assert "quality" not in k.model_dump()
    assert r.model_dump()["threshold"]["false_reject_rate"] == 1e-3


# ------------------------------------------------------------------ judged parts
def test_a_stated_rate_holds_on_good_parts_taught_on_8():
    rate = 0.05  # large enough to measure on 300 parts
    recipe = _recipe(false_reject_rate=rate, min_area_px=1, dilate_px=0)
    taught = _teach(recipe, 8)
    rejected = 0
    for i in range(300):
        d = decide(_part(i), recipe, taught)
        assert d.expected_false_reject_rate == pytest.approx(rate, rel=1e-3)
        rejected += d.verdict != "OK"
    binomial = 2 * math.sqrt(rate * (1 - rate) / 300)
    assert rejected / 300 <= rate + binomial, rejected


def test_a_k_recipe_taught_on_8_is_told_its_rate_and_meets_it_no_better():
    # single-sample detections, as the report counts them (independent samples here: a
    # pair of neighbours over the limit would be much rarer than the report's bound)
    recipe = _recipe(strategy="sigma", k=3.5, per_pixel=True, sigma_floor_factor=0,
                     dilate_px=0, min_area_px=1)
    taught = _teach(recipe, 8)
    report = er.TeachReport.from_taught(taught)
    assert report is not None and report.expected_false_reject_rate > 0.5
    assert report.min_teach_parts is None or report.min_teach_parts > 8
    rejected = sum(decide(_part(i), recipe, taught).verdict != "OK" for i in range(60))
    assert rejected > 10  # what the report warned of


def test_a_rate_recipe_still_finds_a_defect():
    recipe = _recipe(false_reject_rate=1e-3)
    taught = _teach(recipe, 16)
    d = decide(_part(7, spot=1.5), recipe, taught)
    assert d.verdict == "NOK" and len(d.defects) == 1, d.reason
    assert decide(_part(7), recipe, taught).verdict == "OK"

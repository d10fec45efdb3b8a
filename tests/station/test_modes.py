"""Placement modes of the variation model (issue 29, part 2; station.inspection.modes): what
tilt, axial shift and sub-sample placement do to a good part's score is taught from the lot
and fitted to each part, so small defects on steep structure stay visible — and a defect is
not absorbed by the fit, nor a part unlike the lot explained away."""

from __future__ import annotations

import numpy as np
import pytest

from station.inspection import error_rate, modes
from station.inspection.decide import decide
from station.inspection.methods import Processed
from station.inspection.recipes import Recipe, ThresholdSpec
from station.inspection.registration import TeachLot

N = 48
AXIS = (np.arange(N) - (N - 1) / 2) * 0.25
YY, XX = np.mgrid[:N, :N].astype(np.float64)


def _ring(dx: float, dy: float, ellipse: float = 0.0) -> np.ndarray:
    """A steep ring (a lens's bin-crossing ring in CMD) whose centre and shape move with
    the part's tilt and sub-sample place: 1.5 samples wide, radius 12 samples."""
    r = np.hypot((XX - 23.5 - dx) * (1 + ellipse), (YY - 23.5 - dy) * (1 - ellipse))
    return np.exp(-0.5 * ((r - 12.0) / 1.5) ** 2)


def _part(k: int, *, scale: float = 1.0, spot=None, noise: float = 0.01) -> np.ndarray:
    rng = np.random.default_rng([k, 7])
    dx, dy, e = rng.uniform(-0.5, 0.5, 3) * np.array([1.0, 1.0, 0.03]) * scale
    score = 0.2 + _ring(dx, dy, e) + rng.normal(0, noise, (N, N))
    if spot is not None:
        score[spot[0]:spot[0] + 2, spot[1]:spot[1] + 2] += 0.3
    return score


def _lot(n: int, **kw):
    scores = [_part(k, **kw) for k in range(n)]
    judged = [np.ones((N, N), bool) for _ in scores]
    stack = np.stack(scores)
    return scores, judged, stack.mean(0), stack.std(0, ddof=1)


def test_a_lot_with_structured_placement_teaches_modes_and_a_lower_held_out_sigma():
    scores, judged, mean, std = _lot(16)
    out = modes.teach_modes(scores, judged, mean, std)
    m = modes.mode_count(out)
    assert 2 <= m <= 5  # the ring's two shifts (and its ellipse) stand out of the noise
    assert out["score_mode_lot"].shape == (16, m)
    ring = _ring(0, 0) > 0.5
    # on the ring, placement dominated σ; after the modes, σ is near the noise (0.01)
    assert float(np.median(std[ring])) > 5 * float(np.median(out["score_std"][ring]))
    assert float(np.median(out["score_std"])) < 0.03
    # held out: not below the noise itself (the in-sample residual would be)
    assert float(np.median(out["score_std"])) >= 0.009


def test_noise_only_or_a_small_lot_teaches_no_modes():
    rng = np.random.default_rng(3)
    scores = [0.2 + rng.normal(0, 0.01, (N, N)) for _ in range(16)]
    stack = np.stack(scores)
    judged = [np.ones((N, N), bool)] * 16
    assert modes.teach_modes(scores, judged, stack.mean(0), stack.std(0, ddof=1)) == {}
    scores, judged, mean, std = _lot(4)
    assert modes.teach_modes(scores, judged, mean, std) == {}
    scores, judged, mean, std = _lot(16)
    assert modes.teach_modes(scores, judged, mean, std, max_modes=0) == {}


def test_the_fit_follows_placement_but_not_a_defect():
    scores, judged, mean, std = _lot(16)
    taught = {"score_mean": mean.astype(np.float32), "score_std": std.astype(np.float32)}
    taught.update(modes.teach_modes(scores, judged, mean, std))
    part = _part(99, spot=(13, 22))  # a small defect on the ring's inner flank
    mask = np.ones((N, N), bool)
    fitted, coef = modes.apply_modes(part, mask, taught)
    assert coef is not None and coef.shape == (modes.mode_count(taught),)
    resid = part - fitted["score_mean"]
    z = resid / fitted["score_std"]
    away = np.ones((N, N), bool)
    away[10:18, 19:27] = False
    assert float(np.abs(z[away]).max()) < 7  # the ring's move is explained...
    assert float(resid[13:15, 22:24].min()) > 0.25  # ...the defect's +0.3 is not absorbed
    # the defect stands out of the modelled lot far more than out of the raw spread
    raw = (part - mean) / std
    assert float(z[13:15, 22:24].min()) > 3 * float(raw[13:15, 22:24].min())


def test_a_part_unlike_the_lot_is_not_explained_away():
    scores, judged, mean, std = _lot(16)
    taught = {"score_mean": mean.astype(np.float32), "score_std": std.astype(np.float32)}
    taught.update(modes.teach_modes(scores, judged, mean, std))
    lot = np.asarray(taught["score_mode_lot"])
    bound = modes.EXTRAPOLATION * np.abs(lot).max(axis=0)
    everywhere = np.ones((N, N), bool)
    # moved 3 samples (six times the lot's largest move): the ring's residual stays
    far = 0.2 + _ring(3.0, 0.0)
    fitted, coef = modes.apply_modes(far, everywhere, taught)
    assert np.all(np.abs(coef) <= bound + 1e-9)
    assert float(np.abs(far - fitted["score_mean"]).max()) > 0.5
    # ten times the lot's largest excursion along its first mode: clipped to the bound
    big = mean + 10 * np.abs(lot[:, 0]).max() * taught["score_mode_0"]
    _, coef = modes.apply_modes(big, everywhere, taught)
    assert coef[0] == pytest.approx(bound[0])


def _processed(score: np.ndarray) -> Processed:
    return Processed(score.astype(np.float32), AXIS.copy(), AXIS.copy(), np.ones((N, N), bool))


@pytest.mark.parametrize("limit", [6, None])
def test_teach_lot_stores_modes_and_decide_uses_them(limit):
    threshold = {"strategy": "sigma", "k": 6, "per_pixel": True, "dilate_px": 0,
                 "sigma_floor_factor": 0.0}
    if limit is not None:
        threshold["placement_modes"] = limit
    recipe = Recipe(id="r", method="cmd", masks={"part": "field", "edge_margin_mm": 0.0},
                    threshold=threshold, tolerance="1/1×0.1")
    lot = TeachLot(recipe)
    for k in range(16):
        lot.add(_processed(_part(k)))
    taught = lot.taught()
    bad = decide(_processed(_part(201, spot=(13, 22))), recipe, taught)
    if limit is None:  # without the modes (the default) the ring's placement spread hides it
        assert modes.mode_count(taught) == 0
        assert bad.verdict == "OK", bad.defects
        return
    assert modes.mode_count(taught) >= 2
    ok = decide(_processed(_part(200)), recipe, taught)
    assert ok.verdict == "OK", ok.reason
    assert bad.verdict == "NOK" and len(bad.defects) == 1, bad.reason
    cy, cx = bad.defects[0]["center_px"]  # (row, column)
    assert abs(cy - 13.5) <= 1.5 and abs(cx - 22.5) <= 1.5


def test_placement_modes_is_a_recipe_key_dropped_when_unset():
    assert "placement_modes" not in ThresholdSpec(strategy="sigma").model_dump()
    assert "placement_modes" not in ThresholdSpec(strategy="sigma", placement_modes=0).model_dump()
    assert ThresholdSpec(strategy="sigma", placement_modes=2).model_dump()["placement_modes"] == 2
    with pytest.raises(ValueError):
        ThresholdSpec(strategy="sigma", placement_modes=7)


def _flicker(k: int, on: bool) -> np.ndarray:
    """A flat part with a bin-crossing line (column 30) that some good parts show."""
    score = 0.2 + np.random.default_rng([k, 11]).normal(0, 0.01, (N, N))
    if on:
        score[8:40, 30] += 1.0
    return score


def test_a_stated_rate_keeps_the_lots_own_flicker_inside_the_limit():
    """The rate's Gaussian tail does not hold where good parts flicker, and placement
    modes can follow a flicker in the teach lot that a robust fit will not follow in an
    inspected part; the lot shows it: held out, none of its own parts may exceed the
    limit (TeachLot._guard_rate)."""
    recipe = Recipe(id="r", method="cmd", masks={"part": "field", "edge_margin_mm": 0.0},
                    threshold={"false_reject_rate": 0.01, "max_k": 40, "dilate_px": 0,
                               "placement_modes": 6, "pool_px": 0,
                               "sigma_floor_factor": 0.0}, tolerance="1/1×0.1")

    def teach():
        lot = TeachLot(recipe)
        for k in range(16):
            score = _part(k)  # the ring's placement gives the lot its modes ...
            score[8:40, 30] += 1.0 if k in (3, 7, 11) else 0.0  # ... three show the line
            lot.add(_processed(score))
        return lot.taught()

    def line_part():
        score = _part(100)
        score[8:40, 30] += 1.0
        return _processed(score)

    taught = teach()
    assert modes.mode_count(taught) >= 2 and "score_held_out_max" not in taught
    ok = decide(line_part(), recipe, taught)
    assert ok.verdict == "OK", ok.reason  # a good part showing the line, as three taught did
    bad = _part(101, spot=(13, 22))  # a small defect on the ring: still found
    d = decide(_processed(bad), recipe, taught)
    assert d.verdict == "NOK" and len(d.defects) == 1, d.reason

    # the guard itself: σ raised to the largest held-out residual over the multiplier
    lot = TeachLot(recipe)
    for k in range(16):
        lot.add(_processed(_part(k)))
    out = {"score_std": np.full((N, N), 0.01, np.float32),
           "score_held_out_max": np.zeros((N, N), np.float32)}
    out["score_held_out_max"][5, 5] = 1.0
    lot._guard_rate(out)
    assert "score_held_out_max" not in out
    q = error_rate.multiplier_for_rate(0.01, 16, N * N)
    assert float(out["score_std"][5, 5]) == pytest.approx(1.0 / q, rel=1e-4)
    assert float(out["score_std"][6, 6]) == pytest.approx(0.01)
    k_lot = TeachLot(recipe.model_copy(update={"threshold": ThresholdSpec(
        strategy="sigma", per_pixel=True, k=6)}))  # a k recipe keeps its own σ
    out = {"score_std": np.full((N, N), 0.01, np.float32),
           "score_held_out_max": np.ones((N, N), np.float32)}
    k_lot._guard_rate(out)
    assert float(out["score_std"].max()) == pytest.approx(0.01)

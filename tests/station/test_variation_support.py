"""The registered variation model where good parts depart from the taught outline: the
outline's tolerance grows with its perimeter (an elongated part), and a part is judged
only where the taught good parts were (the taught support)."""

from __future__ import annotations

import numpy as np

from pipeline.register import outline_perimeter
from station.inspection.decide import decide
from station.inspection.methods import Processed
from station.inspection.recipes import Recipe
from station.inspection.registration import TeachLot

N = 64
PITCH = 1 / 3
AXIS = (np.arange(N) - (N - 1) / 2) * PITCH


def _recipe(**registration) -> Recipe:
    return Recipe(id="r", method="cmd", masks={"edge_margin_mm": 0.6},
                  threshold={"strategy": "sigma", "k": 8, "per_pixel": True, "dilate_px": 1},
                  tolerance="1/1×0.3", registration=registration)


def _bar(rows=(8, 56), cols=(18, 46), seed=0, glare=0.0, spot=None) -> Processed:
    """A side view of a gob: a bar-shaped part whose edges score high (the outline is an
    intense edge in every light-field image), a little noise inside. ``glare``: score of
    the two rows inside each end (where a tilted part's end faces send light)."""
    rng = np.random.default_rng(seed)
    mask = np.zeros((N, N), bool)
    mask[rows[0]:rows[1], cols[0]:cols[1]] = True
    score = 0.1 + rng.normal(0, 0.005, (N, N))
    edge = mask & ~np.pad(mask[1:-1, 1:-1] & mask[:-2, 1:-1] & mask[2:, 1:-1]
                          & mask[1:-1, :-2] & mask[1:-1, 2:], 1)
    score[edge] += 5.0
    if glare:
        for r in (rows[0] + 2, rows[0] + 3, rows[1] - 4, rows[1] - 3):
            score[r, cols[0]:cols[1]] += glare
    if spot is not None:
        score[spot[0]:spot[0] + 2, spot[1]:spot[1] + 2] += 1.0
    return Processed(score.astype(np.float32), AXIS.copy(), AXIS.copy(), mask)


def _teach(recipe, parts):
    lot = TeachLot(recipe)
    for p in parts:
        lot.add(p)
    return lot.taught()


def test_an_elongated_outline_may_grow_by_a_band_all_round():
    recipe = _recipe()
    taught = _teach(recipe, [_bar(seed=k) for k in range(3)])
    area = float(taught["reg_mask"].sum())
    disc = np.pi * np.sqrt(4 * area / np.pi)
    assert outline_perimeter(taught["reg_mask"]) > 1.1 * disc  # a bar: more edge than a disc
    # Two samples longer at each end (a gob tilted 2° shows its end faces): the same part
    # type. Its equivalent diameter grew 1.7 samples, more than the 1.5 that the tolerance
    # allowed every outline before it was scaled by the perimeter.
    longer = decide(_bar(rows=(6, 58), seed=5), recipe, taught)
    assert longer.verdict == "OK", longer.reason
    shorter = decide(_bar(rows=(16, 48), seed=5), recipe, taught)  # two thirds the length
    assert shorter.verdict == "NOK" and shorter.reason.startswith("wrong part type"), \
        shorter.reason
    assert shorter.defects == []


def test_a_part_is_judged_only_where_the_good_parts_were():
    recipe = _recipe(scale=False)  # the growth at the ends is not taken for a size change
    taught = _teach(recipe, [_bar(seed=k) for k in range(3)])
    assert {"reg_support"} <= set(taught)
    # Grown by 2 samples at each end (a gob tilted 5° shows its end faces), with the end
    # faces' glare, brighter than the taught edges, just inside the new ends: those rows lay
    # outside every taught part's judged area (taught mean there: the background).
    grown = _bar(rows=(6, 58), seed=7, glare=8.0)
    d = decide(grown, recipe, taught)
    assert d.verdict == "OK", d.defects
    assert not d.mask[8:10].any() and d.mask[12, 30]
    unsupported = {k: v for k, v in taught.items() if k != "reg_support"}
    assert decide(grown, recipe, unsupported).verdict == "NOK"  # without the support
    # The support moves with the part: shifted 4 samples, a flaw in its middle is found,
    # and its moved ends are still not judged.
    flawed = _bar(rows=(6, 58), cols=(22, 50), seed=8, glare=8.0, spot=(30, 34))
    d = decide(flawed, recipe, taught)
    assert d.verdict == "NOK" and len(d.defects) == 1, d.defects
    assert d.pose["shift_mm"][0] > 1.0 and not d.mask[8:10].any()


def _cylinder(width: int, seed: int, spot=None, shift: int = 0) -> Processed:
    """A gob seen from the side, ``width`` samples wide: its CMD score has bright lines
    where the deflection crosses a bin, at fixed fractions of the radius (x/R = ±0.4),
    so they move with the part's size."""
    rng = np.random.default_rng(seed)
    mask = np.zeros((N, N), bool)
    c = (N - 1) / 2 + shift
    lo, hi = round(c - width / 2), round(c + width / 2)
    mask[8:56, lo:hi] = True
    score = 0.1 + rng.normal(0, 0.005, (N, N))
    for frac in (-0.4, 0.4):
        score[8:56, round(c + frac * width / 2)] += 3.0
    if spot is not None:
        score[spot[0]:spot[0] + 2, spot[1]:spot[1] + 2] += 1.0
    return Processed(score.astype(np.float32), AXIS.copy(), AXIS.copy(), mask)


def test_a_lot_that_varies_in_size_is_registered_in_size():
    recipe = _recipe()
    taught = _teach(recipe, [_cylinder(w, seed=k) for k, w in enumerate((28, 31, 34))])
    wide = _cylinder(42, seed=9, shift=2)  # wider than every taught part: its lines lie
    d = decide(wide, recipe, taught)       # where no taught part had one
    assert d.verdict == "OK", d.defects
    unscaled = _teach(_recipe(scale=False), [_cylinder(w, seed=k)
                                             for k, w in enumerate((28, 31, 34))])
    assert decide(wide, _recipe(scale=False), unscaled).verdict == "NOK"
    flawed = _cylinder(42, seed=9, shift=2, spot=(30, 30))
    d = decide(flawed, recipe, taught)
    assert d.verdict == "NOK" and len(d.defects) == 1, d.defects
    # A part of another type (half as wide): no size the lot knows.
    other = decide(_cylinder(14, seed=4), recipe, taught)
    assert other.verdict == "NOK" and other.reason.startswith("wrong part type"), other.reason


def test_a_part_cut_by_the_field_is_told_so_with_its_wrong_type():
    recipe = _recipe()
    taught = _teach(recipe, [_bar(seed=k) for k in range(3)])
    # Twice as wide as every taught part and running off the field's top edge: what is
    # seen cannot be the taught part, and the operator is told the field cuts it.
    cut = decide(_bar(rows=(0, 52), cols=(12, 52), seed=3), recipe, taught)
    assert cut.verdict == "NOK" and cut.reason.startswith("wrong part type"), cut.reason
    assert "field's border" in cut.reason and cut.defects == []
    # The same wrong part wholly inside the field: no word of the border.
    whole = decide(_bar(rows=(6, 58), cols=(12, 52), seed=3), recipe, taught)
    assert whole.verdict == "NOK" and whole.reason.startswith("wrong part type"), whole.reason
    assert "border" not in whole.reason

"""The detector-spot measurement's bookkeeping (station.evaluation.spot): the derived suite
gives every scene of a family the spot, and a change is told from the run's noise (the
runs themselves are the bench area ``detector_spot``)."""

from __future__ import annotations

import pytest

from station.evaluation import spot
from station.evaluation.suite import load_suite


def test_with_spot_sets_the_spot_on_every_scene_of_the_family():
    suite = load_suite("quick")
    derived = spot.with_spot(suite, 0.5, families=("lens", "gob"), variants=("CMD", "PSD"))
    assert [f.name for f in derived.families] == ["lens", "gob"]
    assert [v.label for v in derived.variants] == ["CMD", "PSD"]
    assert all(set(v.families) <= {"lens", "gob"} for v in derived.variants)
    for family in derived.families:
        assert family.good_scene().scanner.detector_spot_bins == 0.5
        for part in family.parts:
            assert part.load().scanner.detector_spot_bins == 0.5
    lens = next(f for f in derived.families if f.name == "lens")
    original = next(f for f in suite.families if f.name == "lens")
    # the parts keep their scenes and per-part scanner settings
    assert [p.load().defects for p in lens.parts] == [p.load().defects for p in original.parts]
    assert [p.scanner for p in lens.parts] == [p.scanner for p in original.parts]
    hard = spot.with_spot(suite, 0.0, families=("lens",))
    assert hard.families[0].good_scene().hash() == original.good_scene().hash()
    with pytest.raises(ValueError, match="must be >= 0"):
        spot.with_spot(suite, -1.0, families=("lens",))


def _row(recall, cnr):
    return {"recall": recall, "false_reject_rate": 0.0, "false_detections_per_part": 0.0,
            "cnr_median": cnr, "cnr": {"a": cnr, "b": None}}


def test_changed_names_decisions_and_cnrs_beyond_the_noise():
    assert spot.changed(_row(0.5, 10.0), _row(0.5, 10.3)) == []
    assert spot.changed(_row(0.5, 10.0), _row(0.5, 11.0)) == ["cnr a"]
    assert spot.changed(_row(0.5, 10.0), _row(1.0, 10.0)) == ["recall"]
    res = {"suite": "quick", "spot_bins": 0.5, "rows": [
        {"family": "lens", "variant": "CMD", "hard": _row(0.5, 10.0), "spot": _row(1.0, 20.0),
         "changed": ["recall", "cnr a"]}]}
    md = spot.markdown(res)
    assert "| lens | CMD | 50% → 100% | 0% → 0% | 0.00 → 0.00 | 10.0 → 20.0 | recall, CNR of " \
           "1/2 defects |" in md

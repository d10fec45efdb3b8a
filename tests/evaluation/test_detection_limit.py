"""The detection-limit sweep's bookkeeping (station.evaluation.detection_limit): the plan
of work units for both method families, the limit rule, the cycle-time model and the
tables/charts from unit results (the units' own runs are benchmarks, not tests)."""

from __future__ import annotations

import json

import pytest

from station.evaluation import detection_limit as dl
from station.evaluation.suite import load_suite


def test_plan_is_json_ready_work_units_for_both_families():
    suite = load_suite("quick")
    units = dl.plan(suite)
    assert json.loads(json.dumps(units)) == units
    scanner = [u for u in units if u["group"] == "scanner"]
    camera = [u for u in units if u["group"] == "camera"]
    assert {u["variant"] for u in scanner} == set(dl.SCANNER_VARIANTS)
    assert {u["variant"] for u in camera} == {"bright field", "inverse LF", "ScatterCount"}
    assert len(scanner) == 4 * 2 and len(camera) == 3 * 2
    assert all(u["lot_parts"] == 4 and u["radii_mm"][0] == 0.4 for u in units)
    assert {u["knob"] for u in scanner} == {"48²", "64²"}
    # the camera's knob is its pixel pitch over the same 28.8 mm field
    assert {tuple(u["scene_camera"]["shape"]) for u in camera} == {(72, 72), (96, 96)}
    sc = next(u for u in camera if u["variant"] == "ScatterCount")
    assert sc["threshold"]["strategy"] == "sigma"  # as the shipped lens-ltm-count recipe
    full = dl.plan(suite, full=True)
    assert all(u["lot_parts"] >= 24 for u in full) and full[0]["radii_mm"][0] == 0.5
    assert len([u for u in full if u["group"] == "scanner"]) == 4 * 3
    blocks = [u for u in full if u["acquisition"].get("blocks") == [7, 7]]
    assert len(blocks) == 3 and {u["variant"] for u in blocks} == {"ScatterCount"}
    assert dl.plan(suite, camera_variants=(), placement_variants=()) == scanner
    # the taught variation model at the nominal pose and under the line's placement
    placed = [u for u in units if u["group"] == "placement"]
    assert {u["variant"] for u in placed} == set(dl.PLACEMENT_VARIANTS)
    assert len(placed) == 2 * 2 * 2
    assert {tuple(u["placement"] or ()) for u in placed} == {(), dl.PLACEMENT}
    assert all(u["teach_parts"] == dl.PLACEMENT_TEACH_PARTS for u in placed)
    assert len({u["series"] for u in placed}) == 4
    with pytest.raises(ValueError, match="not in suite"):
        dl.plan(suite, variants=("nope",))
    with pytest.raises(ValueError, match="other method family"):
        dl.plan(suite, variants=("bright field",))
    with pytest.raises(ValueError, match="family 'nope'"):
        dl.plan(suite, family="nope")


def test_limit_rule():
    radii = [0.4, 0.2, 0.1, 0.05]
    f = {"0.4": True, "0.2": True, "0.1": False, "0.05": True}
    assert dl._limit(f, radii, 0.0) == 0.2  # a smaller one found after a miss is luck
    assert dl._limit(f, radii, 0.125) is None  # false rejects: no usable recipe
    assert dl._limit({k: False for k in f}, radii, 0.0) is None


def _unit(variant, knob, limit, cycle, group="scanner"):
    radii = [0.4, 0.2]
    return {"variant": variant, "group": group, "knob": knob, "lot_parts": 24,
            "false_reject_rate": 0.0, "kinds": ["bubble"], "radii_mm": radii,
            "found": {"bubble": {"0.4": limit is not None, "0.2": limit == 0.2}},
            "limit_mm": {"bubble": limit}, "images": 1, "acquisition_s": cycle / 2,
            "processing_s": cycle / 2, "cycle_s": cycle}


def test_tables_and_one_chart_per_family(tmp_path):
    res = dl.summarise([_unit("CMD", "48²", 0.4, 0.05), _unit("CMD", "64²", 0.2, 0.09),
                        _unit("EMD", "48²", None, 0.3),
                        _unit("bright field", "0.3 mm px", 0.2, 0.2, "camera"),
                        _unit("bright field", "0.2 mm px", 0.2, 0.4, "camera")])
    md = dl.markdown(res)
    # best recipe per method: the smallest limit, a tie to the shorter cycle
    assert "| scanner | CMD | 64² | 24 | 0% | 0.2 | 0.090 |" in md
    assert "| camera | bright field | 0.3 mm px | 24 | 0% | 0.2 | 0.200 |" in md
    assert "| scanner | EMD | 48² | 24 | 0% | – | 0.300 |" in md
    assert "| CMD | 64² | 24 | 0% | 0.2 | 1 | 0.045 | 45.0 | nan | 0.090 |" in md
    assert "**Camera family (telecentric camera)**" in md
    paths = dl.charts(res, tmp_path)
    assert [p.name for p in paths] == ["detection_limit_scanner.png",
                                       "detection_limit_camera.png"]
    assert all(p.stat().st_size > 1000 for p in paths)
    only = dl.summarise([_unit("PSD", "48²", 0.4, 0.02)])
    assert [p.name for p in dl.charts(only, tmp_path / "one")] == [
        "detection_limit_scanner.png"]


def test_results_of_the_scanner_only_sweep_still_read():
    # detection_limit.json written before the camera family joined: no group, no knob
    old = {k: v for k, v in _unit("CMD", "", 0.4, 0.05).items() if k not in ("group", "knob")}
    old["spatial"] = [48, 48]
    md = dl.markdown(dl.summarise([old]))
    assert "| scanner | CMD | 48² |" in md


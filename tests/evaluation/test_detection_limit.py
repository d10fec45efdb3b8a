"""The detection-limit sweep's bookkeeping (station.evaluation.detection_limit): the plan
of work units, the limit rule and the table/chart from unit results (the units' own runs
are benchmarks, not tests)."""

from __future__ import annotations

import json

import pytest

from station.evaluation import detection_limit as dl
from station.evaluation.suite import load_suite


def test_plan_is_json_ready_work_units():
    suite = load_suite("quick")
    units = dl.plan(suite)
    assert len(units) == 6 * 2 and json.loads(json.dumps(units)) == units
    assert {u["variant"] for u in units} == {"CMD", "CMD k·σ per pixel", "CMD 3×3", "EMD",
                                            "EMD k·σ per pixel", "PSD"}
    assert all(u["lot_parts"] == 8 and u["radii_mm"][0] == 0.4 for u in units)
    assert len(dl.plan(suite, full=True)) == 18
    with pytest.raises(ValueError, match="not in suite"):
        dl.plan(suite, variants=("nope",))


def test_limit_rule():
    radii = [0.4, 0.2, 0.1, 0.05]
    f = {"0.4": True, "0.2": True, "0.1": False, "0.05": True}
    assert dl._limit(f, radii, 0.0) == 0.2  # a smaller one found after a miss is luck
    assert dl._limit(f, radii, 0.125) is None  # false rejects: no usable recipe
    assert dl._limit({k: False for k in f}, radii, 0.0) is None


def _unit(variant, n, limit, cycle):
    radii = [0.4, 0.2]
    return {"variant": variant, "spatial": [n, n], "lot_parts": 8, "false_reject_rate": 0.0,
            "kinds": ["bubble"], "radii_mm": radii, "found": {"bubble": {"0.4": True,
                                                                         "0.2": limit == 0.2}},
            "limit_mm": {"bubble": limit}, "acquisition_s": cycle / 2,
            "processing_s": cycle / 2, "cycle_s": cycle}


def test_table_and_chart(tmp_path):
    res = dl.summarise([_unit("CMD", 48, 0.4, 0.05), _unit("CMD", 64, 0.2, 0.09),
                        _unit("EMD", 48, None, 0.3)])
    md = dl.markdown(res)
    assert "| CMD | 64×64 | 8 | 0% | 0.2 | 0.045 | 45.0 | nan | 0.090 |" in md
    assert "| EMD | 48×48 | 8 | 0% | – |" in md
    assert dl.chart(res, tmp_path / "limit.png").stat().st_size > 1000

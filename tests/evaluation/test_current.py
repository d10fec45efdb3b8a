"""The Current section of docs/benchmarks.md: cycle-time model, Pareto front, regeneration."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from station.evaluation import charts, current, cycle
from station.evaluation.suite import load_suite


def _row(family: str, variant: str, method: str, process_s: float, recall: float) -> dict:
    return {"family": family, "variant": variant, "method": method, "process_s_min": process_s,
            "process_s_median": process_s, "cnr_median": 10.0, "recall": recall,
            "false_reject_rate": 0.0, "false_detections_per_part": 0.0, "lot_parts": 8}


def _acc() -> dict:
    return {"suite": "quick", "description": "test", "rows": [
        _row("lens", "CMD", "cmd", 0.005, 0.75),
        _row("lens", "CMD 32×32 px", "cmd", 0.002, 0.25),
        _row("lens", "inverse LF", "inverse-lf", 0.0005, 0.625),
        _row("lens", "ScatterCount", "ltm-count", 0.04, 0.125),
        _row("gob", "CMD", "cmd", 0.007, 0.5)]}


def test_cycle_is_modelled_acquisition_plus_processing():
    acc = cycle.annotate(_acc(), load_suite("quick"))
    rows = {(r["family"], r["variant"]): r for r in acc["rows"]}
    cmd = rows["lens", "CMD"]
    assert cmd["acquisition_images"] == 64 * 64          # the quick suite's sampling
    assert cmd["acquisition_s"] == pytest.approx(64 * 64 * 10e-6)
    assert cmd["cycle_s"] == pytest.approx(cmd["acquisition_s"] + 0.005)
    assert rows["lens", "CMD 32×32 px"]["acquisition_images"] == 32 * 32
    assert rows["lens", "inverse LF"]["acquisition_s"] == pytest.approx(2 / 30)  # pose + field
    assert rows["lens", "ScatterCount"]["acquisition_images"] == 255 + 1  # S-matrix + dark
    assert rows["gob", "CMD"]["acquisition_images"] == 96 * 72             # the family's own


def test_pareto_front_keeps_only_unbeaten_points():
    pts = [(10.0, 25.0, "a"), (40.0, 75.0, "b"), (45.0, 70.0, "c"), (50.0, 100.0, "d"),
           (9000.0, 12.0, "e")]
    assert [p[2] for p in charts.pareto_front(pts)] == ["a", "b", "d"]


def test_update_docs_rewrites_only_the_current_block(tmp_path: Path):
    (tmp_path / "accuracy.json").write_text(json.dumps(_acc()))
    docs = tmp_path / "benchmarks.md"
    appendix = "# Appendix: dated investigations\n\nold numbers stay\n"
    docs.write_text(f"# Benchmarks\n\n{current.BEGIN}\nstale\n{current.END}\n\n{appendix}")
    current.update_docs(tmp_path, docs=docs, commit="abc1234", when="2026-12-25 00:00 UTC")
    text = docs.read_text()
    assert text.endswith(appendix) and "stale" not in text
    assert "Commit `abc1234`" in text and "| CMD | `cmd` | 75 % |" in text
    assert (tmp_path / "img" / "accuracy_speed.png").stat().st_size > 10_000
    assert (tmp_path / "img" / "accuracy_speed_gob.png").is_file()
    docs.write_text("# no markers\n")
    with pytest.raises(ValueError, match="markers"):
        current.update_docs(tmp_path, docs=docs)
    with pytest.raises(ValueError, match=r"no accuracy\.json"):
        current.update_docs(tmp_path / "nowhere", docs=docs)

"""The *Current* section of ``docs/benchmarks.md``: today's accuracy against cycle time.

:func:`update_docs` reads an ``accuracy.json`` (``station bench accuracy``; ``make bench``
writes one under ``bench/out/``), adds the cycle time to its rows
(:func:`station.evaluation.cycle.annotate`), draws one accuracy-against-cycle-time chart
per family into ``docs/img/`` (``accuracy_speed.png`` for the first family,
``accuracy_speed_<family>.png`` for the others) and replaces the block between
:data:`BEGIN` and :data:`END` in ``docs/benchmarks.md`` with the tables, stamped with the
commit, the date and the machine. ``make bench`` calls it after the accuracy area;
``station bench current [--from DIR]`` regenerates it from a saved run without rerunning.

Design choice: only the block between the two markers is rewritten, so the dated
investigations below it (the appendix) are never touched by a regeneration.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import subprocess
from pathlib import Path
from typing import Any

from station.evaluation import charts, cycle
from station.evaluation.suite import load_suite

__all__ = ["BEGIN", "DOCS", "END", "current_markdown", "update_docs"]

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs" / "benchmarks.md"
BEGIN = "<!-- current:begin (written by `make bench` / `station bench current`) -->"
END = "<!-- current:end -->"


def _commit() -> str:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, timeout=10, check=True)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _ms(x: float | None) -> str:
    if x is None:
        return "–"
    return f"{x * 1e3:.1f}" if x < 1 else f"{x * 1e3:.0f}"


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.0f} %"


def _chart_name(i: int, family: str) -> str:
    return "accuracy_speed.png" if i == 0 else f"accuracy_speed_{family}.png"


def current_markdown(acc: dict[str, Any], *, commit: str, when: str, machine: str) -> str:
    """The Current section's body for an annotated accuracy result (see :func:`update_docs`)."""
    lines = [f"Commit `{commit}`, {when}, {machine}; suite `{acc.get('suite')}` "
             f"({acc.get('description', '')}). Regenerate with `make bench` or, from a saved "
             "run, `station bench current --from bench/out`.", "",
             "Cycle = modelled acquisition (scanner: one 10 µs exposure per sample; camera: "
             "30 frames/s × the images the method takes; `station/evaluation/cycle.py`) + "
             "the best measured processing time. **Pareto**: no other row of the family is "
             "both faster and of higher recall. False rejects: NOK verdicts on the lot's "
             "defect-free parts. CNR (Eq. 6.19) in **bold** meets the Rose criterion (≥ 5); "
             "the thesis's tables side by side and the per-part detail are in "
             "`bench/out/accuracy.md` and in the appendix.", ""]
    families = list(dict.fromkeys(r["family"] for r in acc["rows"]))
    for i, fam in enumerate(families):
        rows = [r for r in acc["rows"] if r["family"] == fam]
        front = {p[2] for p in charts.pareto_front(
            [(r["cycle_s"], r["recall"], r["variant"]) for r in rows
             if r.get("cycle_s") is not None and r.get("recall") is not None])}
        lines += [f"**Family `{fam}`** (lot of {rows[0].get('lot_parts', '–')} defect-free "
                  "parts)", "",
                  "| variant | method | recall | median CNR | false rejects | false det./part "
                  "| acquisition [ms] | processing [ms] | cycle [ms] | Pareto |",
                  "|---|---|---:|---:|---:|---:|---:|---:|---:|:---:|"]
        for r in sorted(rows, key=lambda r: r.get("cycle_s") or 0.0):
            c = r.get("cnr_median")
            cnr = "–" if c is None else (f"**{c:.1f}**" if c >= 5 else f"{c:.1f}")
            fd = r.get("false_detections_per_part")
            lines.append(
                f"| {r['variant']} | `{r['method']}` | {_pct(r.get('recall'))} | {cnr} | "
                f"{_pct(r.get('false_reject_rate'))} | {'–' if fd is None else f'{fd:.1f}'} | "
                f"{_ms(r.get('acquisition_s'))} | {_ms(r.get('process_s_min'))} | "
                f"{_ms(r.get('cycle_s'))} | {'●' if r['variant'] in front else ''} |")
        lines += ["", f"![accuracy against cycle time, {fam}](img/{_chart_name(i, fam)})", ""]
    lines += ["Detection limit against cycle time (`station bench limit`, its own sweep): "
              "[scanner family](img/detection_limit_scanner.png), "
              "[camera family](img/detection_limit_camera.png), "
              "[taught variation model at the nominal pose and under the line's placement]"
              "(img/detection_limit_placement.png)."]
    return "\n".join(lines)


def update_docs(source: Path, *, docs: Path = DOCS, img_dir: Path | None = None,
                commit: str | None = None, when: str | None = None) -> Path:
    """Regenerate the charts and the Current section of ``docs`` from
    ``source/accuracy.json`` (or ``source`` itself when it is a file); returns ``docs``.

    Raises ValueError when the JSON or the two markers are missing.
    """
    path = source if source.is_file() else source / "accuracy.json"
    if not path.is_file():
        raise ValueError(f"{path}: no accuracy.json (run `station bench accuracy` first)")
    acc = json.loads(path.read_text())
    cycle.annotate(acc, load_suite(acc["suite"]))
    img_dir = img_dir or docs.parent / "img"
    img_dir.mkdir(parents=True, exist_ok=True)
    families = list(dict.fromkeys(r["family"] for r in acc["rows"]))
    for i, fam in enumerate(families):
        charts.accuracy_speed(acc, img_dir / _chart_name(i, fam), family=fam)
    text = docs.read_text()
    if BEGIN not in text or END not in text:
        raise ValueError(f"{docs}: the markers {BEGIN!r} … {END!r} are missing")
    machine = f"machine of {os.cpu_count()} CPU cores (the writer's)"
    stamp = when or dt.datetime.fromtimestamp(path.stat().st_mtime, dt.UTC).strftime(
        "%Y-%m-%d %H:%M UTC")
    body = current_markdown(acc, commit=commit or _commit(), when=f"run of {stamp}",
                            machine=machine)
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    docs.write_text(f"{head}{BEGIN}\n{body}\n{END}{tail}")
    return docs

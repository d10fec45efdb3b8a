"""Error rates measured against the ones teaching states (issue 29): the drawn lens, the gob
and the headlamp, each recipe stating 0.001 per part and taught on 16 good parts, judged
on ``parts`` more good parts (100; quick mode 30) at the nominal pose and at the line's
placement (±2 mm, ±5°), with and without the placement modes; and noise ×1–8 with the
acquisition gate. Same as ``station bench rates``; writes ``rates.json`` / ``rates.md``."""

from __future__ import annotations

from station.evaluation.cli import DEFAULT_OUT, rates


def run(quick: bool) -> str:
    md = rates(DEFAULT_OUT, parts=30 if quick else 100)
    return md + f"\n\n(files in {DEFAULT_OUT})"

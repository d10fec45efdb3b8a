"""Stability (issue 8): false rejects and CNR of each method against shift, tilt, index,
geometry variation, noise, laser drift and defect size, with the breakdown points.

``run(quick)`` sweeps the ``quick`` (or ``full``) suite of ``config/bench/``, writes JSON,
Markdown and ``stability.png`` under ``bench/out/`` and returns the Markdown tables.
Same as ``station bench stability [--full]``.
"""

from __future__ import annotations

from station.evaluation.cli import DEFAULT_OUT, stability


def run(quick: bool) -> str:
    _, md = stability("quick" if quick else "full", DEFAULT_OUT)
    return md + f"\n\n(files in {DEFAULT_OUT})"

"""Accuracy against speed (issue 8): CNR, recall, false rejects and processing time per method.

``run(quick)`` runs the ``quick`` (or ``full``) suite of ``config/bench/`` through the
station's method objects, writes JSON, Markdown and PNG charts under ``bench/out/``
and returns the Markdown tables, the thesis's CNR tables beside ours included.
Same as ``station bench accuracy [--full]``.
"""

from __future__ import annotations

from station.evaluation.cli import DEFAULT_OUT, accuracy


def run(quick: bool) -> str:
    _, md = accuracy("quick" if quick else "full", DEFAULT_OUT)
    return md + f"\n\n(files in {DEFAULT_OUT})"

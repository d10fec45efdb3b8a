"""Detection limit against cycle time (issue 11 item 4): the smallest bubble and opaque
absorber each scanner recipe finds at 100 % recall with no false reject, against the
recipe's cycle time (spatial sampling is the knob). Same as ``station bench limit``;
the reduced sweep in quick mode (``--full``: the full plan, 24 lot parts)."""

from __future__ import annotations

from station.evaluation.cli import DEFAULT_OUT, detection_limit


def run(quick: bool) -> str:
    _, md = detection_limit("quick" if quick else "full", DEFAULT_OUT)
    return md + f"\n\n(files in {DEFAULT_OUT})"

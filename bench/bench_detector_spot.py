"""The scanner's detector spot (issue 11 item 3): the accuracy evaluation with hard
binning and with a Gaussian spot of σ = 0.5 bins on every scene of a family, side by side
(recall, false rejects, false detections, CNRs). Quick mode: the lens family; ``--full``:
every family of the quick suite (lens, gob, headlamp, door glass) — the measurement behind
each scene's ``scanner.detector_spot_bins`` default (docs/benchmarks.md)."""

from __future__ import annotations

from station.evaluation import spot


def run(quick: bool) -> str:
    res = spot.run_spot_effect("quick", families=("lens",) if quick else None)
    return spot.markdown(res) + f"\n({res['wall_s']:.0f} s)"

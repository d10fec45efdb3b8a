"""Detection limit against cycle time (issue 11 item 4): the smallest bubble and opaque
absorber each recipe of the scanner family (CMD 9×9, CMD 3×3, EMD, PSD) and of
the camera family (bright field, inverse light field, ScatterCount) finds at 100 % recall
with no false reject, against the recipe's cycle time (sampling — scanner samples, camera
pixel pitch — is the knob). Same as ``station bench limit --serial``: the quick sweep
(4 lot parts, a few minutes on two cores) in quick mode; ``--full``: the full plan (24 lot
parts, serial here — spread it with ``station bench limit --full --workers N``). Writes one
chart per family (``detection_limit_scanner.png``, ``detection_limit_camera.png``)."""

from __future__ import annotations

from station.evaluation.cli import DEFAULT_OUT, detection_limit


def run(quick: bool) -> str:
    _, md = detection_limit("quick" if quick else "full", DEFAULT_OUT)
    return md + f"\n\n(files in {DEFAULT_OUT})"

"""Cycle time of an accuracy row: modelled acquisition plus measured processing.

The model is the detection-limit bench's (:mod:`station.evaluation.detection_limit`):

* scanner methods (``cmd``, ``emd``, ``euclidean``, ``psd``): one exposure per sample,
  ``lines × points × exposure_us`` (10 µs unless the acquisition names it; the line
  flyback is left out);
* camera methods: one frame per image at :data:`CAMERA_FPS` (the thesis's 30 frames per
  second), or the exposure where that is longer, times the images the method takes —
  bright field, collimated, dark field one; inverse light field two (pose image, then the
  taught field moved to the part; one with ``registration.enabled: false``); schlieren
  a dark frame plus the S-matrix series of its angle bins (the bins one by one without
  ``multiplex``); ScatterCount / ScatterWidth a dark frame plus the series of its source
  blocks (15 × 15 by default); the fusions one frame per dark-field source (20).

Design choice: the accuracy bench measures processing only, so the cycle is added to its
rows after the run (:func:`annotate`) from the suite that made them — charts and tables of
an older ``accuracy.json`` can be regenerated without rerunning the bench.
"""

from __future__ import annotations

from typing import Any

from pipeline.multiplex import s_matrix_order
from station.evaluation.acquire import DIRECT_METHODS, camera_acquisition, scanner_acquisition
from station.evaluation.suite import Suite

__all__ = ["CAMERA_FPS", "acquisition_images", "acquisition_s", "annotate"]

#: Frames per second of the camera (thesis 4.5 and 7.3: 30 Hz).
CAMERA_FPS = 30.0
_ONE_FRAME = frozenset({"brightfield", "collimated", "darkfield"})
_FUSION_SOURCES = 20


def _series(n: int, multiplex: bool) -> int:
    return (s_matrix_order(n) if multiplex else n) + 1  # + the dark frame


def acquisition_images(method: str, acquisition: dict[str, Any]) -> int:
    """Exposures (scanner: samples) or camera frames one part costs with ``acquisition``."""
    if method in DIRECT_METHODS:
        m, n = acquisition.get("spatial", (64, 64))
        return int(m) * int(n)
    if method in _ONE_FRAME:
        return 1
    if method == "inverse-lf":
        reg = acquisition.get("registration", {}) or {}
        return 2 if reg.get("enabled", True) else 1
    if method == "schlieren-cmd":
        a, b = acquisition.get("angular", (9, 9))
        return _series(int(a) * int(b), bool(acquisition.get("multiplex", True)))
    if method in ("ltm-count", "ltm-width"):
        a, b = acquisition.get("blocks", (15, 15))
        return _series(int(a) * int(b), acquisition.get("mode", "hadamard") == "hadamard")
    if method.startswith("fusion"):
        return int(acquisition.get("channels", _FUSION_SOURCES))
    return 1


def acquisition_s(method: str, acquisition: dict[str, Any]) -> float:
    """Modelled acquisition time of one part (s); see the module docstring."""
    images = acquisition_images(method, acquisition)
    exposure_s = float(acquisition.get("exposure_us", 10.0)) * 1e-6
    if method in DIRECT_METHODS:
        return images * exposure_s
    return images * max(1.0 / CAMERA_FPS, exposure_s)


def annotate(acc: dict[str, Any], suite: Suite) -> dict[str, Any]:
    """Add ``acquisition_images``, ``acquisition_s`` and ``cycle_s`` (acquisition + best
    processing time) to every row of an accuracy result made with ``suite``; in place.

    Rows whose family or variant the suite does not know are left without them.
    """
    variants = {v.label: v for v in suite.variants}
    families = {f.name: f for f in suite.families}
    for row in acc.get("rows", []):
        fam, var = families.get(row.get("family")), variants.get(row.get("variant"))
        if fam is None or var is None:
            continue
        good = fam.good_scene()
        if row["method"] in DIRECT_METHODS:
            acq = scanner_acquisition(good, suite.scanner, fam.scanner, var.acquisition)
        else:
            acq = camera_acquisition(good, suite.camera, fam.camera, var.acquisition)
        row["acquisition_images"] = acquisition_images(row["method"], acq)
        row["acquisition_s"] = acquisition_s(row["method"], acq)
        if row.get("process_s_min") is not None:
            row["cycle_s"] = row["acquisition_s"] + row["process_s_min"]
    return acc

"""Lens metrology and defect classes in the decide step (issue 24).

Lens metrology (recipe ``optics``, :class:`~station.inspection.recipes.OpticsSpec`): the
part's mean-deflection field — the PSD means, or the deflection map's bin-edge crossings
(:func:`pipeline.optics.bin_crossings`: a beam narrower than a bin has its centroid
quantised to the bin centre, the edge crossings are exact) — is fitted robustly over the
judged samples (the rim is outside them, a defect is down-weighted by the fit) by
:func:`pipeline.optics.fit_lens`; the part's focal length against the nominal
(``optics.focal_mm`` or the teach lot's median) and its decentration against
``decenter_tol_mm`` decide before any defect: a wrong power is not a large defect.

Defect classes (:func:`classify`): per defect, the signatures the scanner measures over
the defect's samples against a ring of samples around it —

* ``power_ratio``: the least transmitted power in the defect over the ring's median
  (an absorber loses light; a scatterer also sends some out of the detector's range);
* ``spread_mrad``: the largest rise of the beam's angular RMS spread over the ring's
  (a bubble or a scratch fans the beam out; an absorber leaves the rays it passes alone);
* ``deflection_mrad``: the largest change of the mean deflection from the fitted lens
  field (from the ring's median residual): a shape defect bends the beam as a whole;
* ``elongation``: length / width of the outline.

Rule (its physics in ``docs/optics.md``): elongation ≥ 4 and length ≥ 1 mm → ``scratch``;
else power ratio < 0.85 with spread rise < 20 mrad → ``inclusion`` (light lost, not
redirected); else deflection change ≥ 5 mrad with power ratio ≥ 0.85 → ``shape``
(light kept, bent); else spread rise ≥ 20 mrad or power ratio < 0.85 → ``bubble``;
else ``unknown``. A method without beams (camera methods) classes by elongation only.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from pipeline import optics
from station.inspection.masks import inspectable_mask

__all__ = ["CLASSES", "classify", "judge", "measure", "teach_values"]

CLASSES = ("bubble", "inclusion", "scratch", "shape", "unknown")
#: Rule thresholds (see the module docstring).
ELONGATION, SCRATCH_MIN_MM, POWER_LOSS, SPREAD_MRAD, DEFLECTION_MRAD = 4.0, 1.0, 0.85, 20.0, 5.0


def measure(processed: Any, recipe: Any, mask: np.ndarray | None = None) -> optics.LensFit | None:
    """Fit the part's lens field over ``mask`` (default: the method's part less the recipe's
    edge margin); None when the recipe does not measure optics or the method has no field."""
    spec = recipe.optics
    beams = getattr(processed, "beams", {}) or {}
    if not spec.enabled or not ("w" in beams or "crossings" in beams):
        return None
    if mask is None:
        mask = inspectable_mask(processed.mask, processed.x_mm, processed.y_mm, recipe.masks)
    part = np.asarray(processed.mask, bool)
    if not part.any() or not mask.any():
        return None
    yy, xx = np.nonzero(part)  # the mechanical centre: the part outline's centroid
    centre = (float(np.interp(xx.mean(), np.arange(processed.x_mm.size), processed.x_mm)),
              float(np.interp(yy.mean(), np.arange(processed.y_mm.size), processed.y_mm)))
    try:
        if "crossings" in beams:
            pts = np.asarray(beams["crossings"], np.float64)
            col = np.clip(np.searchsorted(processed.x_mm, pts[:, 0]), 0, mask.shape[1] - 1)
            row = np.clip(np.searchsorted(processed.y_mm, pts[:, 1]), 0, mask.shape[0] - 1)
            return optics.fit_lens_points(pts[mask[row, col]], centre_mm=centre,
                                          degree=spec.degree)
        return optics.fit_lens(beams["w"], processed.x_mm, processed.y_mm, mask,
                               centre_mm=centre, degree=spec.degree)
    except ValueError:
        return None


def teach_values(fit: optics.LensFit) -> np.ndarray:
    """One teach part's row of ``optics_lot``: focal (mm), decentration x, y (mm)."""
    return np.array([fit.focal_mm, *fit.decenter_mm], np.float64)


def judge(fit: optics.LensFit | None, recipe: Any,
          taught: dict[str, Any]) -> tuple[str | None, dict[str, Any] | None]:
    """The part's ``optics`` content and, out of tolerance, its reason (None: in tolerance).

    The reason names the figure and the tolerance: ``"power +1.3 % (focal length 32.40 mm
    against 32.82 mm), tolerance ±1 %"``, ``"decentration 0.25 mm, tolerance 0.1 mm"``.
    """
    spec = recipe.optics
    if fit is None:
        return (None, None)
    content = fit.content()
    lot = taught.get("optics_lot")
    nominal = spec.focal_mm
    if nominal is None and lot is not None and np.size(lot):
        lot = np.asarray(lot, np.float64).reshape(-1, 3)
        nominal = float(np.median(lot[:, 0]))
        sd = round(float(lot[:, 0].std(ddof=1)), 5) if lot.shape[0] > 1 else None
        content["lot"] = {"n": int(lot.shape[0]),
                          "focal_mean_mm": round(float(lot[:, 0].mean()), 4),
                          "focal_sigma_mm": sd}
    reason = None
    if nominal is not None:
        dp = (nominal / fit.focal_mm - 1.0) * 100.0  # power error, %
        content.update(nominal_focal_mm=round(nominal, 4), power_error_pct=round(dp, 3),
                       focal_tol_pct=spec.focal_tol_pct)
        if not abs(dp) <= spec.focal_tol_pct:
            reason = (f"power {dp:+.1f} % (focal length {fit.focal_mm:.2f} mm against "
                      f"{nominal:.2f} mm), tolerance ±{spec.focal_tol_pct:g} %")
    dec = float(np.hypot(*fit.decenter_mm))
    if reason is None and spec.decenter_tol_mm is not None:
        content["decenter_tol_mm"] = spec.decenter_tol_mm
        if not dec <= spec.decenter_tol_mm:
            reason = (f"decentration {dec:.3f} mm ({fit.decenter_mm[0]:+.3f}, "
                      f"{fit.decenter_mm[1]:+.3f}), tolerance {spec.decenter_tol_mm:g} mm")
    content["ok"] = reason is None
    return reason, content


def _stat(values: np.ndarray, how: str) -> float:
    v = values[np.isfinite(values)]
    if not v.size:
        return float("nan")
    return float({"min": np.min, "max": np.max, "median": np.median}[how](v))


def classify(defects: list[dict[str, Any]], labels: np.ndarray, processed: Any,
             fit: optics.LensFit | None, mask: np.ndarray) -> None:
    """Add ``class`` and ``signature`` to each defect (in place); see the module docstring.

    ``labels`` (H, W): defect ``i`` is label ``i + 1``; ``mask``: the judged samples.
    """
    beams = getattr(processed, "beams", {}) or {}
    power, spread, w = beams.get("power"), beams.get("spread"), beams.get("w")
    residual = None
    if w is not None and fit is not None:
        xx, yy = np.meshgrid(processed.x_mm, processed.y_mm)
        residual = np.hypot(*np.moveaxis(np.asarray(w, np.float64) - fit.evaluate(xx, yy),
                                         -1, 0)) * 1e3
    kernel = np.ones((3, 3), np.uint8)
    for i, d in enumerate(defects):
        region = labels == i + 1
        near = cv2.dilate(region.astype(np.uint8), kernel, iterations=1) > 0
        ring = (cv2.dilate(region.astype(np.uint8), kernel, iterations=3) > 0) & ~near
        ring &= np.asarray(processed.mask, bool)
        sig: dict[str, float | None] = {}
        length, width = float(d.get("length_mm", 0.0)), float(d.get("width_mm", 0.0))
        elong = length / width if width > 0 else 1.0
        sig["elongation"] = round(elong, 3)
        if power is not None and ring.any():
            ref = _stat(power[ring], "median")
            sig["power_ratio"] = round(_stat(power[region], "min") / ref, 4) if ref > 0 else None
        if spread is not None and ring.any():
            sig["spread_mrad"] = round(1e3 * (_stat(spread[region], "max")
                                              - _stat(spread[ring], "median")), 3)
        if residual is not None and ring.any():
            sig["deflection_mrad"] = round(_stat(residual[region], "max")
                                           - _stat(residual[ring], "median"), 3)
        sig = {k: (None if v is not None and not np.isfinite(v) else v) for k, v in sig.items()}
        d["class"], d["signature"] = _rule(sig, length), sig


def _rule(sig: dict[str, float | None], length_mm: float) -> str:
    elong = sig.get("elongation") or 1.0
    if elong >= ELONGATION and length_mm >= SCRATCH_MIN_MM:
        return "scratch"
    pr, sp, de = sig.get("power_ratio"), sig.get("spread_mrad"), sig.get("deflection_mrad")
    lossy = pr is not None and pr < POWER_LOSS
    scatters = sp is not None and sp >= SPREAD_MRAD
    if lossy and not scatters:
        return "inclusion"
    if de is not None and de >= DEFLECTION_MRAD and not lossy:
        return "shape"
    if scatters or lossy:
        return "bubble"
    return "unknown"

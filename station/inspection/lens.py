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
* ``scatter``: the largest rise, over the ring's, of the power outside the beam's brightest
  2×2 bins as a share of the *incident* power (the ring's median beam power) — a bubble or
  a scratch fans the beam out; an absorber leaves the rays it passes alone, and the
  detector's noise floor on a beam it left 1 % of its light is not scatter;
* ``deflection_mrad`` (PSD) / ``misdirected`` (deflection map): the largest change of the
  mean deflection from, or the share of power outside the bins of, the expected field — the
  fitted lens field, or without one the plane fitted to the ring's mean deflections (the
  part's local field): a shape defect bends the beam as a whole;
* ``elongation``: length / width of the outline.

Rule (its physics in ``docs/optics.md``): elongation ≥ 4 and length ≥ 1 mm → ``scratch``;
else power ratio < 0.85 without scatter (< 0.05 of the incident power outside the 2×2 bins) →
``inclusion`` (light lost, not redirected); else bent but not lossy (PSD: mean deflection
changed ≥ 5 mrad; deflection map: ≥ 0.3 of a beam outside the bins the expected field
predicts), or ≥ 0.1 of the defect's beams bent with their power kept (the smooth flank
of a surface cut) → ``shape``; else scatter or loss → ``bubble``; else ``unknown``. A
method without beams (camera methods) classes by elongation only. The deflection map
carries ``power_ratio``, ``scatter``, ``misdirected`` and ``bent_share``; the PSD only
``deflection_mrad`` (its means have no power: a bubble and an absorber look alike).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from pipeline import optics
from station.inspection.masks import inspectable_mask

__all__ = ["CLASSES", "class_at", "classify", "judge", "measure", "teach_values"]

CLASSES = ("bubble", "inclusion", "scratch", "shape", "unknown")
#: Rule thresholds (see the module docstring).
ELONGATION, SCRATCH_MIN_MM, POWER_LOSS, SCATTER, DEFLECTION_MRAD, MISDIRECTED = (
    4.0, 1.0, 0.85, 0.05, 5.0, 0.3)
BENT_SHARE = 0.1


def measure(processed: Any, recipe: Any, mask: np.ndarray | None = None) -> optics.LensFit | None:
    """Fit the part's lens field over ``mask`` (default: the method's part less the recipe's
    edge margin); None when the recipe does not measure optics or the method has no field."""
    spec = recipe.optics
    beams = getattr(processed, "beams", {}) or {}
    if not spec.enabled or "w" not in beams:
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
        if "map" not in beams:
            return optics.fit_lens(beams["w"], processed.x_mm, processed.y_mm, mask,
                                   centre_mm=centre, degree=spec.degree or 5)
        counts, angle = beams["map"], float(beams["max_angle_deg"])
        fit = optics.fit_lens_points(
            optics.bin_crossings(counts, angle, processed.x_mm, processed.y_mm, mask),
            centre_mm=centre, degree=spec.degree or 3)
        if "beam_diameter_mm" not in beams:
            return fit
        for _ in range(2):  # the split beams' exact tangents, with the power refined
            fit = optics.fit_lens_points(
                optics.beam_edge_samples(counts, angle, processed.x_mm, processed.y_mm, mask,
                                         float(beams["beam_diameter_mm"]), 1.0 / fit.focal_mm),
                centre_mm=centre, degree=spec.degree or 3)
        return fit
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
    if how == "min":
        return float(np.min(v))
    return float(np.max(v)) if how == "max" else float(np.median(v))


def classify(defects: list[dict[str, Any]], labels: np.ndarray, processed: Any,
             fit: optics.LensFit | None, mask: np.ndarray) -> None:
    """Add ``class`` and ``signature`` to each defect (in place); see the module docstring.

    ``labels`` (H, W): defect ``i`` is label ``i + 1``; ``mask``: the judged samples.
    """
    beams = getattr(processed, "beams", {}) or {}
    power, w, counts = beams.get("power"), beams.get("w"), beams.get("map")
    spill = tol = None
    if counts is not None and defects:
        # Power outside each beam's brightest 2×2 bins, in counts: normalised by the
        # *incident* power (the ring's), not the beam's own — a beam an absorber left with
        # 1 % of its light has the detector's noise floor for a "share" (the noise of 81
        # bins over 1 % of a beam), but redirects nothing.
        spill = np.nan_to_num(optics.beam_scatter(counts)) * np.nan_to_num(
            np.asarray(1.0 if power is None else power, np.float64))
        bin_t = 2 * np.tan(np.radians(float(beams["max_angle_deg"]))) / counts.shape[3]
        # the beam's own spread (|P|·a) and a quarter of a bin of error of the field
        reach = (0.5 * float(beams.get("beam_diameter_mm", 0.0)) / abs(fit.focal_mm)
                 if fit is not None and np.isfinite(fit.focal_mm) else 0.0)
        tol = reach + 0.25 * bin_t
    xx, yy = np.meshgrid(processed.x_mm, processed.y_mm)
    kernel = np.ones((3, 3), np.uint8)
    part = np.asarray(processed.mask, bool)
    for i, d in enumerate(defects):
        region = labels == i + 1
        near = cv2.dilate(region.astype(np.uint8), kernel, iterations=1) > 0
        ring = (cv2.dilate(region.astype(np.uint8), kernel, iterations=3) > 0) & ~near & part
        length, width = float(d.get("length_mm", 0.0)), float(d.get("width_mm", 0.0))
        sig: dict[str, float | None] = {"elongation": round(length / width, 3) if width > 0
                                        else 1.0}
        if ring.any():
            ref = float("nan")
            if power is not None:
                ref = _stat(power[ring], "median")
                sig["power_ratio"] = _round(_stat(power[near], "min") / ref if ref > 0 else
                                            float("nan"), 4)
            field = _field(fit, w, power, xx, yy, near, ring)
            if spill is not None and ref > 0:
                sig["scatter"] = _round((_stat(spill[near], "max")
                                         - _stat(spill[ring], "median")) / ref, 4)
            if field is not None and counts is not None and tol is not None:
                angle = float(beams["max_angle_deg"])
                bent_near, bent_ring = (optics.misdirected(
                    counts[sel][:, None], angle, e[:, None], tol)[:, 0]
                    for sel, e in ((near, field[0]), (ring, field[1])))
                sig["misdirected"] = _round(_stat(bent_near, "max")
                                            - _stat(bent_ring, "median"), 4)
                if power is not None and np.isfinite(ref) and ref > 0:
                    # the defect's samples whose beam was bent but kept its power
                    kept = (bent_near >= MISDIRECTED) & (power[near] >= POWER_LOSS * ref)
                    sig["bent_share"] = round(float(np.mean(kept)), 4)
            elif field is not None and w is not None and counts is None:  # a PSD field
                de_near, de_ring = (np.hypot(*(np.asarray(w, np.float64)[sel] - e).T) * 1e3
                                    for sel, e in ((near, field[0]), (ring, field[1])))
                sig["deflection_mrad"] = _round(_stat(de_near, "max")
                                                - _stat(de_ring, "median"), 3)
        d["class"], d["signature"] = _rule(sig, length), sig


def _field(fit: optics.LensFit | None, w: np.ndarray | None, power: np.ndarray | None,
           xx: np.ndarray, yy: np.ndarray, near: np.ndarray,
           ring: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The mean deflection each beam of ``near`` and of ``ring`` should have, (n, 2) each:
    the fitted lens field, or — a part without a lens fit — the plane fitted to the
    ring's own mean deflections (the part's local field to first order: a shape defect
    bends the beam against the part around it). None where neither is known."""
    if fit is not None:
        return fit.evaluate(xx[near], yy[near]), fit.evaluate(xx[ring], yy[ring])
    if w is None:
        return None
    lit = ring & (np.asarray(power) > 0) if power is not None else ring
    if np.count_nonzero(lit) < 6:
        return None
    a = np.stack([np.ones(np.count_nonzero(lit)), xx[lit], yy[lit]], axis=1)
    coef, *_ = np.linalg.lstsq(a, np.asarray(w, np.float64)[lit], rcond=None)

    def at(sel: np.ndarray) -> np.ndarray:
        return np.stack([np.ones(np.count_nonzero(sel)), xx[sel], yy[sel]], axis=1) @ coef

    return at(near), at(ring)


def class_at(truth: np.ndarray, labels: np.ndarray,
             defects: list[dict[str, Any]]) -> dict[str, Any]:
    """``class`` and ``signature`` of the defect (``labels``: defect ``i`` is label ``i + 1``)
    that covers most of ``truth`` grown by one sample — as
    :func:`pipeline.metrics.match_detections` matches; ``{}`` where none touches it."""
    near = cv2.dilate(np.asarray(truth, np.uint8), np.ones((3, 3), np.uint8)) > 0
    ids, counts = np.unique(labels[near & (labels > 0)], return_counts=True)
    if not ids.size or int(ids[np.argmax(counts)]) > len(defects):
        return {}
    d = defects[int(ids[np.argmax(counts)]) - 1]
    return {"class": d.get("class"), "signature": d.get("signature")}


def _round(v: float, nd: int) -> float | None:
    return round(v, nd) if np.isfinite(v) else None


def _rule(sig: dict[str, float | None], length_mm: float) -> str:
    elong = sig.get("elongation") or 1.0
    if elong >= ELONGATION and length_mm >= SCRATCH_MIN_MM:
        return "scratch"
    pr, sc = sig.get("power_ratio"), sig.get("scatter")
    lossy = pr is not None and pr < POWER_LOSS
    scatters = sc is not None and sc >= SCATTER
    de, mis = sig.get("deflection_mrad"), sig.get("misdirected")
    bends = (de is not None and de >= DEFLECTION_MRAD) or (mis is not None and mis >= MISDIRECTED)
    if lossy and not scatters:
        return "inclusion"
    if (bends and not lossy) or (sig.get("bent_share") or 0.0) >= BENT_SHARE:
        return "shape"
    if scatters or lossy:
        return "bubble"
    return "unknown"

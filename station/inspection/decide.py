"""The common decide step: score image → defects → ISO 10110 tolerance → verdict.

Every method ends in a :class:`~station.inspection.methods.base.Processed` score image; this
module turns it into a decision the same way for all of them, so the daemon and
``station inspect`` cannot disagree:

0. registration (:mod:`station.inspection.registration`, recipes taught on good parts): the part's
   pose relative to the taught reference; the taught images, excluded design features and
   the taught support (where every good part was judged) move with it; a part that
   cannot be registered is NOK "misplaced" or "wrong part type";
1. the inspectable mask = the method's mask (the part) — or the outline the recipe
   gives (``masks.part``: ``field``, a circle, a rect) — shrunk by the recipe's
   edge margin (the outline is an intense edge in every light-field image, not
   a defect) minus the recipe's excluded design features, grown by the score's
   reach (a gradient at a sample next to a zone sees into it) and, for a registered
   part, cut to the taught support;
2. the threshold by the recipe's strategy (fixed, taught k·σ — each pixel's σ floored
   at ``sigma_floor_factor`` × the median taught σ of the judged pixels — or the
   part's own robust k·MAD over the judged pixels) — or the method's own threshold
   when it derived one;
3. connected components (:func:`pipeline.segment.find_defects`) → defects with centre (mm), area
   (mm²), ISO 10110 grade number √area (mm), peak score;
4. the tolerance (:mod:`station.inspection.tolerance`) → verdict OK/NOK with a reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from pipeline import segment
from pipeline.register import Pose, move_mask
from pipeline.robust import highpass_sigma, median_sigma
from station.inspection import error_rate, lens, modes, quality, registration
from station.inspection import tolerance as iso
from station.inspection.masks import inspectable_mask, pixel_pitch_mm
from station.inspection.methods.base import Processed
from station.inspection.recipes import Recipe, ThresholdSpec

__all__ = ["WHITE_NOISE_RATIO", "AcquisitionNoise", "Decision", "acquisition_noise", "decide",
           "inspectable_mask", "pixel_pitch_mm", "threshold_image"]


#: A residual whose high-pass σ at lag 2 exceeds this multiple of that at lag 1 is
#: spatially structured — the part changed, not its acquisition noise (white noise: 1).
WHITE_NOISE_RATIO = 1.4


@dataclass(frozen=True)
class AcquisitionNoise:
    """How noisy this part's acquisition is against the teach's (:func:`acquisition_noise`).

    Attributes
    ----------
    level : float
        The high-pass σ of the part's residual from the taught mean over the taught one
        (≈ 1 for an acquisition as noisy as at teach time).
    widened : bool
        Whether ``level`` exceeds the recipe's ``noise_tolerance``, so the variation model
        is widened by ``offset`` and ``extra_sigma``.
    offset : float
        Robust location (median) of the residual over the judged samples, ≥ 0: a noisier
        acquisition raises a distance score everywhere (score units).
    extra_sigma : float
        Δσ: √(spread² − expected²), spread the residual's robust σ, expected the taught
        median σ scaled for a new part (√(1 + 1/n)); ≥ 0 (score units).
    scale : float
        spread / expected, ≥ 1: where a sample's taught σ is above the typical one its
        score is more sensitive to the noise (a structured zone, few counts), so its σ
        is widened at least by this factor.
    """

    level: float
    widened: bool
    #: The residual's high-pass σ at lag 2 over that at lag 1: ≈ 1 for white noise; a
    #: structured residual (a part that changed as a whole: another index, a shifted ring
    #: pattern) is larger, and is not taken for noise.
    whiteness: float = 1.0
    offset: float = 0.0
    extra_sigma: float = 0.0
    scale: float = 1.0

    def content(self) -> dict[str, Any]:
        warning = (f"acquisition noise {self.level:.1f}× the taught level: the variation "
                   "model was widened (lower sensitivity); check the light source and "
                   "detector, or prepare the recipe again" if self.widened else None)
        return {"level": round(self.level, 3), "widened": self.widened,
                "whiteness": round(self.whiteness, 3) if np.isfinite(self.whiteness) else None,
                "offset": round(self.offset, 6), "extra_sigma": round(self.extra_sigma, 6),
                "scale": round(self.scale, 3), "warning": warning}


@dataclass
class Decision:
    verdict: str
    reason: str | None
    defects: list[dict[str, Any]]
    tolerance: list[dict[str, Any]] = field(default_factory=list)
    threshold: float | None = None
    mask: np.ndarray | None = None
    labels: np.ndarray | None = None
    #: ``{"shift_mm": [x, y], "rotation_deg": r}`` relative to the taught reference; None
    #: when the recipe has no registration model (nothing taught, or a given outline).
    pose: dict[str, Any] | None = None
    #: The registration's pose itself (sample units), for callers that move masks with it.
    placement: Pose | None = None
    #: The acquisition's noise against the teach's; None without a taught noise level.
    noise: AcquisitionNoise | None = None
    #: Lens metrology (:func:`station.inspection.lens.judge`); None where not measured.
    optics: dict[str, Any] | None = None
    #: The threshold the components were cut at: a float or the per-pixel (H, W) array
    #: (``threshold`` is its median); the artifacts draw score ÷ this.
    threshold_map: np.ndarray | float | None = None
    #: The per-part false-reject rate the recipe version's taught lot promises
    #: (:mod:`station.inspection.error_rate`); None without a taught ``sigma`` lot.
    expected_false_reject_rate: float | None = None
    #: The quality gate's figures (:mod:`station.inspection.quality`): ``degraded``, and
    #: ``noise_level`` / ``beam_power_ratio`` where measured; None where nothing was.
    acquisition: dict[str, Any] | None = None
    #: The fitted lens field (:class:`pipeline.optics.LensFit`) behind ``optics``, for the
    #: power-map artifact; not part of the content.
    lens_fit: Any = None

    @property
    def degraded(self) -> bool:
        """The acquisition was too degraded to judge (the reason says why)."""
        return bool(self.acquisition and self.acquisition.get("degraded"))

    def content(self) -> dict[str, Any]:
        """The JSON-ready part of a result's content."""
        return {
            "verdict": self.verdict,
            "reason": self.reason,
            "defects": self.defects,
            "tolerance": self.tolerance,
            "threshold": self.threshold,
            "pose": self.pose,
            "acquisition_noise": self.noise.content() if self.noise is not None else None,
            "optics": self.optics,
            "expected_false_reject_rate": self.expected_false_reject_rate,
            "acquisition_quality": self.acquisition,
        }


def acquisition_noise(
    score: np.ndarray, mask: np.ndarray, spec: ThresholdSpec, taught: dict[str, np.ndarray],
) -> AcquisitionNoise | None:
    """This part's acquisition noise against the teach's, and how to widen the model.

    The part's residual from the taught mean, ``score − score_mean``, holds its own
    manufacturing variation, any defect and the acquisition noise. Its high-pass σ
    (:func:`pipeline.robust.highpass_sigma`, second differences) over the judged samples
    cancels what varies slowly and, by its median, ignores local defects; against the
    taught level (``score_noise``, the same statistic of the teach lot, scaled for a new
    part by √(1 + 1/n)) it says whether the acquisition is noisier than at teach time —
    a laser ageing, a detector degrading — rather than whether the part differs. Noise is
    white: the same statistic at lag 2 is as large as at lag 1, where a part that changed
    as a whole (another refractive index moves every ring of its score) leaves a
    spatially structured residual, larger at lag 2 (beyond :data:`WHITE_NOISE_RATIO`: not
    noise, no widening — the part is judged as taught). Beyond
    ``spec.noise_tolerance`` the residual's own robust offset and spread widen the model
    (``σ = max(√(σ_taught² + Δσ²), s·σ_taught)`` with ``s`` = spread / expected, the mean
    raised by the offset): every good part's score rises and scatters with the noise —
    most where its taught σ is largest — and a per-pixel σ taught on a few parts at the
    nominal noise would call all of it defects.

    Parameters
    ----------
    score : ndarray of shape (H, W)
    mask : ndarray of bool, shape (H, W)
        The judged samples.
    spec : ThresholdSpec
    taught : dict
        ``score_mean``, ``score_std``, ``score_count``, ``score_noise`` (the taught images
        already moved to the part).

    Returns
    -------
    AcquisitionNoise or None
        None for a strategy other than ``sigma``, without a taught noise level, or where
        it cannot be measured (too few judged samples).
    """
    level0 = taught.get("score_noise")
    mean, std = taught.get("score_mean"), taught.get("score_std")
    if spec.strategy != "sigma" or level0 is None or mean is None or std is None \
            or np.shape(mean) != np.shape(score) or not mask.any():
        return None
    n = max(int(np.asarray(taught.get("score_count", 2))), 2)
    expected = float(level0) * float(np.sqrt(1.0 + 1.0 / n))
    residual = np.asarray(score, np.float64) - np.asarray(mean, np.float64)
    measured = highpass_sigma(residual, mask)
    if not (np.isfinite(measured) and expected > 0):
        return None
    level = measured / expected
    wide = highpass_sigma(residual, mask, lag=2)
    whiteness = wide / measured if measured > 0 and np.isfinite(wide) else float("inf")
    if spec.noise_tolerance <= 0 or level <= spec.noise_tolerance \
            or not whiteness <= WHITE_NOISE_RATIO:
        return AcquisitionNoise(level, False, whiteness)
    offset, spread = median_sigma(residual[mask])
    typical = float(np.median(np.asarray(std, np.float64)[mask])) * float(np.sqrt(1.0 + 1.0 / n))
    extra = float(np.sqrt(max(spread * spread - typical * typical, 0.0)))
    scale = max(spread / typical, 1.0) if typical > 0 else 1.0
    return AcquisitionNoise(level, True, whiteness, max(offset, 0.0), extra, scale)


def threshold_image(
    score: np.ndarray,
    mask: np.ndarray,
    spec: ThresholdSpec,
    taught: dict[str, np.ndarray],
    noise: AcquisitionNoise | None = None,
) -> np.ndarray | float:
    """The threshold of ``spec`` for ``score``: a float or a per-pixel (H, W) array.

    ``noise`` (:func:`acquisition_noise`), when ``widened``: the taught mean is raised by
    its offset and each taught σ widened to max(√(σ² + Δσ²), scale·σ) before the
    threshold is drawn.

    Raises
    ------
    ValueError
        When ``sigma`` is asked for without taught statistics, or their shape differs.
    """
    reference = None
    k = spec.k
    if spec.strategy == "sigma":
        mean, std = taught.get("score_mean"), taught.get("score_std")
        if mean is None or std is None:
            raise ValueError("threshold strategy 'sigma' needs taught statistics; "
                             "prepare the recipe")
        if mean.shape != score.shape:
            raise ValueError(
                f"taught statistics have shape {mean.shape} but the score image is "
                f"{score.shape}; the acquisition changed since teaching — prepare the recipe again"
            )
        count = int(np.asarray(taught.get("score_count", 2)))
        if noise is not None and noise.widened:
            mean = np.asarray(mean, np.float32) + np.float32(noise.offset)
            std = np.asarray(std, np.float32)
            std = np.maximum(np.sqrt(np.square(std) + np.float32(noise.extra_sigma) ** 2),
                             std * np.float32(noise.scale))
        if spec.false_reject_rate is not None and mask.any():
            # A stated per-part rate: the pooled σ and the multiplier of this part's judged
            # samples (station.inspection.error_rate).
            std = error_rate.pooled_sigma(std, mask, spec.pool_px)
            k = error_rate.multiplier_for_rate(
                spec.false_reject_rate, max(count - modes.mode_count(taught), 2),
                int(np.count_nonzero(mask)))
        reference = segment.ReferenceStatistics(mean=mean, std=std, count=count)
    if spec.strategy == "mad" and not mask.any():
        return float("inf")
    sigma_floor = 0.0
    if reference is not None:
        sigma_floor = max(spec.sigma_floor,
                          spec.sigma_floor_factor * segment.robust_sigma(reference, mask=mask))
    thr = segment.compute_threshold(
        score, spec.strategy, value=spec.value, k=k, reference=reference,
        per_pixel=spec.per_pixel, mask=mask, floor=spec.floor, sigma_floor=sigma_floor)
    if spec.strategy == "sigma" and spec.per_pixel and spec.dilate_px > 0:
        size = 2 * spec.dilate_px + 1
        thr = cv2.dilate(np.asarray(thr, np.float32), np.ones((size, size), np.uint8))
    return thr


def _defects(
    score: np.ndarray, thr: np.ndarray | float, mask: np.ndarray, x_mm: np.ndarray,
    y_mm: np.ndarray, min_area_px: int,
) -> tuple[list[dict[str, Any]], np.ndarray]:
    seg = segment.find_defects(score, thr, mask=mask, x_mm=x_mm, y_mm=y_mm,
                               min_area_px=min_area_px)
    out: list[dict[str, Any]] = []
    for d in seg.defects:
        top, left, bottom, right = d.bbox_px
        ys, xs = np.nonzero(seg.labels[top:bottom, left:right] == d.label)
        ys, xs = ys + top, xs + left
        # Score-weighted centre: a gradient lights up the flanks around a defect, and the
        # stronger flanks are the nearer ones, so weighting pulls the centre onto it.
        wgt = score[ys, xs].astype(np.float64)
        wgt = wgt - wgt.min() + 1e-12
        cx = float(np.interp(np.average(xs, weights=wgt), np.arange(x_mm.size), x_mm))
        cy = float(np.interp(np.average(ys, weights=wgt), np.arange(y_mm.size), y_mm))
        out.append({
            "center_mm": [round(cx, 4), round(cy, 4)],
            "centroid_mm": [round(d.center_mm[0], 4), round(d.center_mm[1], 4)],
            "center_px": [round(d.centroid_px[0], 2), round(d.centroid_px[1], 2)],
            "bbox_px": list(d.bbox_px),
            "area_px": d.area_px,
            "area_mm2": round(d.area_mm2, 6),
            "grade_mm": round(d.grade_mm, 4),
            "length_mm": round(d.length_mm, 4),
            "width_mm": round(d.width_mm, 4),
            "score": d.peak_score,
        })
    return out, seg.labels


def decide(processed: Processed, recipe: Recipe, taught: dict[str, np.ndarray]) -> Decision:
    """Judge one processed part by ``recipe``; see the module docstring for the steps."""
    decision = _decide(processed, recipe, taught)
    report = error_rate.TeachReport.from_taught(taught)
    if report is not None and recipe.threshold.strategy == "sigma":
        decision.expected_false_reject_rate = float(f"{report.expected_false_reject_rate:.4g}")
    _gate(decision, processed, recipe, taught)
    return decision


def _gate(decision: Decision, processed: Processed, recipe: Recipe,
          taught: dict[str, np.ndarray]) -> None:
    """The acquisition quality gate (:mod:`station.inspection.quality`): beyond the
    recipe's limits the part is NOK "acquisition degraded: …" with no defect list — never
    OK, whatever was found (zero false accepts first); below them, as judged."""
    power = processed.quality.get("beam_power")
    power0 = taught.get("acq_power")
    figures: dict[str, Any] = {}
    if decision.noise is not None and np.isfinite(decision.noise.level):
        figures["noise_level"] = round(float(decision.noise.level), 3)
    if power is not None and power0 is not None and float(np.asarray(power0)) > 0:
        figures["beam_power_ratio"] = round(float(power) / float(np.asarray(power0)), 4)
    if not figures:
        return
    reason = quality.degraded_reason(
        recipe.quality, recipe.threshold.noise_tolerance, noise=decision.noise, power=power,
        taught_power=None if power0 is None else float(np.asarray(power0)),
        white_ratio=WHITE_NOISE_RATIO)
    decision.acquisition = {"degraded": reason is not None, **figures}
    if reason is not None:
        decision.acquisition["found_defects"] = len(decision.defects)
        decision.verdict, decision.reason = "NOK", reason
        decision.defects, decision.tolerance = [], []
        if decision.labels is not None:
            decision.labels = np.zeros_like(decision.labels)


def _decide(processed: Processed, recipe: Recipe, taught: dict[str, np.ndarray]) -> Decision:
    score = np.asarray(processed.score, dtype=np.float32)
    if not np.all(np.isfinite(score[processed.mask])):
        raise ValueError("score image has NaN or infinite values inside the inspectable mask")
    reg = registration.register(processed, recipe, taught)
    if reg is None:
        reg = registration.from_method(processed, recipe, taught)
    if reg is not None:
        taught = reg.taught
    if reg is not None and reg.judged is not None:
        mask = reg.judged  # drawn by the registration at the part's pose
    else:
        mask = inspectable_mask(processed.mask, processed.x_mm, processed.y_mm, recipe.masks,
                                pose=reg.pose if reg is not None else None,
                                reach_px=processed.reach_px,
                                close_gaps=processed.mask_gaps)
    support = taught.get("reg_support") if reg is not None else None
    if reg is not None and support is not None and np.shape(support) == mask.shape:
        # A variation model speaks only where it was taught: a sample that no good part
        # had judged (beyond a taught outline — a part grown by a tilt, a wider one of the
        # lot) has no taught mean or spread to compare with.
        mask = mask & move_mask(np.asarray(support).astype(bool), reg.pose)
    pose = reg.pose_dict if reg is not None else None
    placement = reg.pose if reg is not None else None
    if reg is not None and reg.reason:
        # Not the taught part, or not where it can be judged: no list of defects.
        return Decision("NOK", reg.reason, [], [], None, mask, np.zeros(score.shape, np.int32),
                        pose, reg.pose)
    part_samples = int(np.count_nonzero(processed.mask))
    if part_samples and not mask.any():
        # A part was found but nothing of it may be judged: "no defect found" would be a
        # verdict on nothing. The method's own reason, when it has one, says more.
        m = recipe.masks
        return Decision(
            "NOK", processed.reason or (
                f"nothing to judge: the recipe's masks leave none of the part's "
                f"{part_samples} samples inspectable (edge margin {m.edge_margin_mm:g} mm, "
                f"{len(m.exclude)} excluded zone(s)"
                + (", judged only where the teach lot was" if support is not None else "")
                + "): check masks.edge_margin_mm and masks.exclude against the part"),
            [], [], None, mask, np.zeros(score.shape, np.int32), pose, placement)
    # Lens metrology first: a lens of the wrong power or centring is NOK for that, with
    # no defect list (a wrong glass is not a large defect).
    fit = lens.measure(processed, recipe, mask)
    optics_reason, optics_content = lens.judge(fit, recipe, taught)
    if optics_reason:
        return Decision("NOK", optics_reason, [], [], None, mask, np.zeros(score.shape, np.int32),
                        pose, placement, optics=optics_content, lens_fit=fit)
    noise = None
    if processed.threshold is None and recipe.threshold.strategy == "sigma":
        # the taught placement modes fitted to this part (station.inspection.modes)
        taught, _ = modes.apply_modes(score, mask, taught)
    if processed.threshold is not None:
        thr: np.ndarray | float = processed.threshold
    else:
        noise = acquisition_noise(score, mask, recipe.threshold, taught)
        thr = threshold_image(score, mask, recipe.threshold, taught, noise)
    defects, labels = _defects(score, thr, mask, processed.x_mm, processed.y_mm,
                               recipe.min_area_px)
    if np.ndim(thr) == 0:
        thr_value: float | None = float(thr)
    else:
        thr_value = float(np.median(np.asarray(thr)[mask])) if mask.any() else None
    for d in defects:
        d["score_ratio"] = round(d["score"] / thr_value, 4) if thr_value else None
    lens.classify(defects, labels, processed, fit, mask)
    if processed.reason:
        return Decision("NOK", processed.reason, defects, [], thr_value, mask, labels, pose,
                        placement, noise, optics_content, thr, lens_fit=fit)
    ok, reason, results = iso.evaluate(recipe.iso_tolerance, defects)
    return Decision(
        "OK" if ok else "NOK", reason, defects, [r.to_dict() for r in results], thr_value, mask,
        labels, pose, placement, noise, optics_content, thr, lens_fit=fit,
    )

"""The registered variation model: teach good parts in one reference frame, then register
every inspected part before it is judged against them.

Teaching (:class:`TeachLot`): the first good part's outline (the method's own part mask)
is the reference; every good part's pose relative to it is estimated
(:func:`pipeline.register.estimate_pose`: shift, rotation and — where it moves the
outline's ends by a sample or more — size along the principal axes, since the structure
of a score scales with the part) and its score image moved back into the reference frame
before it enters the per-pixel mean, σ and maximum, so the lot's own placement and size
scatter does not blur the model. The lot's outline descriptors (diameter, area, the
outline's residual after registration, the size) give the taught spread, and the samples
every good part was judged on (moved into the reference frame) the taught *support*: a
part is judged only there (:func:`station.inspection.decide.decide`), since beyond it the model has
no taught mean or spread.

Inspection (:func:`register`): the part's pose relative to the reference is estimated
from its outline; the taught images (``score_mean``, ``score_std``, ``score_max``) are
moved to it by nearest-sample moves, the recipe's design-feature exclusions are drawn
where the part lies (:func:`station.inspection.masks.inspectable_mask` with the pose). A part that
cannot be registered is NOK with a reason in words instead of a list of defects:

* ``misplaced`` — the shift or rotation exceeds the recipe's capture range
  (``registration.capture_mm`` / ``capture_deg``);
* ``wrong part type`` — the outline's diameter or area lies outside the taught spread
  (mean ± max(``spread_k``·σ, a band 1.5 samples wide all round the outline)), or after
  registration the outline still differs from the taught one by more than twice the lot's
  largest residual (and more than a band one sample wide), or — for a part the field may
  cut — its registered size lies outside the taught lot's. For a part that reaches the
  field's border the reason adds that the field may cut it (the placement or the
  recipe's field, rather than the part, may be at fault).
* ``wrong part type`` — a part of the taught outline whose score image does not have
  the taught structure (another curvature, another type of the same diameter): the
  normalised cross-correlation of its registered score, clipped at the taught maximum
  envelope so that a defect weighs no more than its area, with the taught mean over the
  judged area (:func:`structure_match`) lies below ``STRUCTURE_MATCH`` (half the taught
  structure) and below the lot's by more than max(``spread_k``·σ,
  ``STRUCTURE_LOT_FACTOR``·(1 − the lot's lowest)). The lot's values are each teach part's match
  against the parts taught before it (the first part has none), so a lot of n parts gives
  n − 1 of them, slightly lower than an unseen good part's against the whole lot.
  Needs the taught per-pixel statistics (``threshold.strategy: sigma``).

A part near the field's border, which may cut it, is registered by the overlap of its
outline with the reference outline moved and cut alike
(:func:`pipeline.register.match_outline`) — the centre of what is seen is biased — and
judged where it is seen; its type is told by that overlap away from the border alone
(its diameter and area are those of the cut outline, and the judged outline recedes from
the field's edge where the edge cuts the part).

Registration applies where the method finds the part's outline (``masks.part: auto``)
and the taught outlines lie wholly inside the field; otherwise nothing is stored and
results carry no pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.register import (
    Outline,
    Pose,
    border_band,
    describe_outline,
    match_outline,
    move_image,
    move_mask,
    outline_perimeter,
    outline_residual,
    refine_shift,
    subsample_envelope,
)
from station.inspection.outline import (
    EDGE_PX,
    MOVED_KEYS,
    SAMPLES_TOLERANCE,
    STRUCTURE_LOT_FACTOR,
    STRUCTURE_MATCH,
    judged_samples,
    outline_pose,
    registrable,
    sample_pitch,
    structure_match,
    subsample_registered,
)
from station.inspection.teaching import TeachLot

__all__ = ["MOVED_KEYS", "STRUCTURE_LOT_FACTOR", "STRUCTURE_MATCH", "Registration",
           "TeachLot", "from_method", "register", "structure_match"]


@dataclass
class Registration:
    """The outcome of registering one part.

    Attributes
    ----------
    pose : Pose
    pose_dict : dict
        ``{"shift_mm": [x, y], "rotation_deg": r}`` (the result's ``pose``).
    reason : str or None
        Why the part cannot be judged ("misplaced: ...", "wrong part type: ..."), or None.
    taught : dict
        The taught images moved to the part (other entries as taught).
    judged : ndarray of bool, shape (H, W), or None
        The part's judged samples, the recipe's masks drawn at ``pose``
        (:func:`station.inspection.masks.inspectable_mask`), where :func:`register` drew them
        (a part it can judge); None otherwise.
    """

    pose: Pose
    pose_dict: dict[str, Any]
    reason: str | None
    taught: dict[str, Any]
    judged: np.ndarray | None = None


def _band_grown(band: np.ndarray) -> np.ndarray:
    """The border band grown by the judged outline's recession (``EDGE_PX`` more)."""
    return border_band(band.shape, 2 * EDGE_PX)


def _spread(values: np.ndarray, k: float, floor: float) -> tuple[float, float]:
    mean = float(np.mean(values))
    sd = float(np.std(values, ddof=1)) if values.size > 1 else 0.0
    return mean, max(k * sd, floor)


def _scale_outside(pose: Pose, lot: np.ndarray, reference: Outline, k: float) -> str | None:
    """Why the part's registered size lies outside the taught lot's, or None (a part the
    field may cut is told by it where its diameter and area cannot tell)."""
    for i, name in enumerate(("length", "width")):
        ext = math.sqrt(3.0) * reference.spread_px[i]  # the reference's half-extent
        if pose.scale[i] == 1.0 or not math.isfinite(ext) or ext <= 0:
            continue  # not measured (the border may cut it) or below a sample
        mean, tol = _spread(lot[:, 3 + i], k, SAMPLES_TOLERANCE / ext)
        if abs(pose.scale[i] - mean) > tol:
            return (f"{name} {pose.scale[i]:.1%} of the taught reference's, taught "
                    f"{mean:.1%} ± {tol:.1%}")
    return None


def _misplaced(pose_dict: dict[str, Any], spec: Any) -> str | None:
    """Why a part at ``pose_dict`` lies outside the recipe's capture range, or None."""
    sx, sy = pose_dict["shift_mm"]
    shift = math.hypot(sx, sy)
    rot = abs(pose_dict["rotation_deg"])
    if shift > spec.capture_mm:
        return (f"misplaced: shifted {shift:.2f} mm ({sx:+.2f}, {sy:+.2f}) from the taught "
                f"position, capture range {spec.capture_mm:g} mm")
    if rot > spec.capture_deg:
        return (f"misplaced: rotated {rot:.1f}° from the taught position, capture range "
                f"{spec.capture_deg:g}°")
    return None


def _envelope(recipe: Any) -> bool:
    """Whether the taught spread moves as its maximum over the sub-sample neighbourhood: not
    where the recipe's per-pixel threshold is dilated (``threshold.dilate_px`` ≥ 1), whose
    maximum over the ±1 sample neighbourhood already holds the samples that bracket the
    exact place — both would widen a ring's threshold by two samples."""
    spec = getattr(recipe, "threshold", None)
    return int(getattr(spec, "dilate_px", 0) or 0) < 1


def _outcome(pose: Pose, pose_dict: dict[str, Any], reason: str | None,
             taught: dict[str, Any], subsample: bool = False,
             envelope: bool = True) -> Registration:
    """The registration with the taught images moved to a part that can be judged:
    nearest-sample moves, or (``subsample``) the mean by interpolation to the pose's exact
    place and the spread and maximum by the nearest sample or (``envelope``) as their
    maximum over the samples that bracket it (:func:`pipeline.register.subsample_envelope`),
    so a one-sample-wide ring keeps its taught level either way."""
    moved = dict(taught)
    if reason is None and subsample:
        for key in MOVED_KEYS:
            if key not in taught:
                continue
            if key == "score_mean" or key.startswith("score_mode_"):
                moved[key] = move_image(taught[key], pose, subsample=True)
            else:
                moved[key] = (subsample_envelope(taught[key], pose) if envelope
                              else move_image(taught[key], pose))
    elif reason is None and not pose.is_identity():
        for key in MOVED_KEYS:
            if key in taught:
                moved[key] = move_image(taught[key], pose)
    return Registration(pose, pose_dict, reason, moved)


def register(processed: Any, recipe: Any, taught: dict[str, Any]) -> Registration | None:
    """Register ``processed`` (its part mask) against the taught reference.

    Returns
    -------
    Registration, or None when the recipe has no registration model (nothing taught,
    registration disabled, or the outline is given by the recipe) or no part was found.
    """
    ref_arr = taught.get("reg_outline")
    if ref_arr is None or not registrable(recipe):
        return None
    mask = np.asarray(processed.mask, bool)
    if not mask.any():
        return None
    spec = recipe.registration
    reference = Outline.from_array(ref_arr)
    part = describe_outline(mask)
    ref_mask = np.asarray(taught["reg_mask"]).astype(bool)
    band = border_band(mask.shape, EDGE_PX)
    pose = outline_pose(reference, ref_mask, part, mask, recipe)
    near_edge = bool((mask & band).any())
    if near_edge or bool((move_mask(ref_mask, pose) & band).any()):
        # The centre of what is seen is biased by the cut: match like with like.
        pose = match_outline(ref_mask, mask, pose)
        moved_ref = move_mask(ref_mask, pose)
        near_edge = near_edge or bool((moved_ref & band).any()) \
            or int(moved_ref.sum()) < int(ref_mask.sum())
    subsample = subsample_registered(recipe) and "reg_image" in taught
    if subsample and np.shape(taught["reg_image"]) == mask.shape:
        # to a fraction of a sample, from the structure inside the outline
        pose, _ = refine_shift(taught["reg_image"], processed.score, pose,
                               mask & ~_band_grown(band) if near_edge else mask)
    dx, dy = sample_pitch(processed.x_mm, processed.y_mm)
    pose_dict = pose.to_dict((dx, dy))
    pitch = math.sqrt(dx * dy)
    reason = _misplaced(pose_dict, spec)
    lot = np.asarray(taught.get("reg_lot", np.zeros((0, 3))), np.float64)
    lot = lot.reshape(-1, lot.shape[-1] if lot.ndim == 2 else 3)
    if lot.shape[1] == 3:  # taught before the scale was registered: the taught lot had none
        lot = np.hstack([lot, np.ones((lot.shape[0], 2))])
    if reason is None and lot.shape[0]:
        perimeter = outline_perimeter(ref_mask)
        a_mean, a_tol = _spread(lot[:, 1], spec.spread_k, perimeter * SAMPLES_TOLERANCE)
        d_mean = float(np.mean(lot[:, 0]))
        # the same band as a change of the equivalent diameter: dA = π·d·dd/2
        _, d_tol = _spread(lot[:, 0], spec.spread_k,
                           2.0 * perimeter * SAMPLES_TOLERANCE / (math.pi * max(d_mean, 1.0)))
        # A part the field's border may cut is seen smaller: only the outline's overlap
        # with the reference away from the border can tell its type.
        whole = not near_edge
        if whole and abs(part.diameter_px - d_mean) > d_tol:
            reason = (f"wrong part type: outline diameter {part.diameter_px * pitch:.2f} mm, "
                      f"taught {d_mean * pitch:.2f} ± {d_tol * pitch:.2f} mm")
        elif whole and abs(part.area_px - a_mean) > a_tol:
            reason = (f"wrong part type: outline area {part.area_px * dx * dy:.1f} mm², "
                      f"taught {a_mean * dx * dy:.1f} ± {a_tol * dx * dy:.1f} mm²")
        elif not whole and (why := _scale_outside(pose, lot, reference, spec.spread_k)):
            reason = f"wrong part type: {why}"
        else:
            residual = outline_residual(ref_mask, mask, pose,
                                        ignore=_band_grown(band) if near_edge else None)
            # A band one sample wide round the outline is perimeter/area of it (≈ 4/d for
            # a disc of diameter d): a shape test tighter than the size tests above.
            limit = max(2.0 * float(lot[:, 2].max()), perimeter / max(a_mean, 1.0))
            if residual > limit:
                reason = (f"wrong part type: the outline differs from the taught one after "
                          f"registration ({residual:.1%} of it, taught up to {limit:.1%})")
    if reason is not None and near_edge and reason.startswith("wrong part type"):
        # What is seen of a part the field cuts is not the whole part: say so, so that the
        # operator checks the placement and the field before doubting the part's type.
        reason += ("; the part reaches the scan field's border, so the field may cut it: "
                   "check its placement and that the recipe's field contains the whole part")
    out = _outcome(pose, pose_dict, reason, taught, subsample=subsample,
                   envelope=_envelope(recipe))
    if reason is None:
        out.judged = judged_samples(processed, recipe, pose)
        out.reason = _structure_reason(processed, recipe, out)
    return out


def _structure_reason(processed: Any, recipe: Any, reg: Registration) -> str | None:
    """"wrong part type: ..." when the part's score lacks the taught structure (over
    ``reg.judged``), or None."""
    lot = np.asarray(reg.taught.get("reg_structure", []), np.float64).ravel()
    moved = reg.taught
    if lot.size == 0 or reg.judged is None or "score_mean" not in moved \
            or "score_max" not in moved \
            or np.shape(moved["score_mean"]) != np.shape(processed.score):
        return None
    value = structure_match(processed.score, moved["score_mean"], moved["score_max"],
                            reg.judged)
    if value is None:
        return None
    sd = float(np.std(lot, ddof=1)) if lot.size > 1 else 0.0
    low = float(lot.min())
    # below half the taught structure, and below the lot by more than its spread and three
    # times its own disagreement (a lot whose parts match each other poorly — strong
    # variation, little structure — says little about what another part may look like)
    limit = min(STRUCTURE_MATCH, low - max(recipe.registration.spread_k * sd,
                                           STRUCTURE_LOT_FACTOR * (1.0 - low)))
    if value >= limit:
        return None
    return (f"wrong part type: the score image lacks the taught structure (match "
            f"{value:.2f} with the taught mean, good parts {lot.min():.2f}–{lot.max():.2f}, "
            f"limit {limit:.2f}): same outline, other optics (curvature, thickness or type)")


def from_method(processed: Any, recipe: Any, taught: dict[str, Any]) -> Registration | None:
    """The registration of a method that estimates the part's pose itself
    (:attr:`~station.inspection.methods.base.Processed.pose`, e.g. the fusion methods' phase
    correlation against the taught all-channel image): the capture range of the recipe
    applies as in :func:`register`, the taught statistics move with the part.

    A method that could not register the part says so in ``processed.reason``
    (``"misplaced: ..."``); that reason is kept.

    Returns
    -------
    Registration, or None when the method reports no pose.
    """
    pose = getattr(processed, "pose", None)
    if pose is None:
        return None
    spec = recipe.registration
    dx, dy = sample_pitch(processed.x_mm, processed.y_mm)
    pose_dict = pose.to_dict((dx, dy))
    reason = processed.reason if (processed.reason or "").startswith("misplaced") else None
    if reason is None:
        reason = _misplaced(pose_dict, spec)
    return _outcome(pose, pose_dict, reason, taught)

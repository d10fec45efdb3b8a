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
part is judged only there (:func:`station.decide.decide`), since beyond it the model has
no taught mean or spread.

Inspection (:func:`register`): the part's pose relative to the reference is estimated
from its outline; the taught images (``score_mean``, ``score_std``, ``score_max``) are
moved to it by nearest-sample moves, the recipe's design-feature exclusions are drawn
where the part lies (:func:`station.decide.inspectable_mask` with the pose). A part that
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
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from pipeline.register import (
    Outline,
    Pose,
    border_band,
    describe_outline,
    estimate_pose,
    match_outline,
    move_image,
    move_mask,
    normalised_correlation,
    outline_perimeter,
    outline_residual,
)
from pipeline.robust import highpass_sigma

__all__ = ["MOVED_KEYS", "STRUCTURE_LOT_FACTOR", "STRUCTURE_MATCH", "Registration",
           "TeachLot", "from_method", "register", "structure_match"]

#: Taught images that are moved with the part.
MOVED_KEYS = ("score_mean", "score_std", "score_max")
#: A good part's outline may lie this many samples further out or in, all round, than
#: the taught ones: its sub-sample place (up to half a sample on each side) plus what
#: registration in the plane cannot undo — a tilt out of the plane or the form of the part
#: (a gob tilted 2° shows its end faces: its outline grows by 0.8 mm, 2.4 samples of
#: equivalent diameter). As an area that band is perimeter × width, so an elongated part
#: gets more of it than a disc of the same area (the diameter and area below are of the
#: disc of the outline's area).
_SAMPLES_TOLERANCE = 1.5
#: A part whose outline comes this close to the field's border (samples) may be cut by
#: it: where the field's edge cuts a part, the judged outline recedes from the edge (a
#: sample is judged only where its whole beam and its gradient neighbours lie on the part,
#: pipeline.part.beam_inside: one pitch, a beam and one sample), so such a part is told by
#: the overlap of its outline away from the border, not by its diameter or area.
_EDGE_PX = 3
#: A part whose score-structure match lies below this (and below the lot, see
#: ``STRUCTURE_LOT_FACTOR``) is of another type: its score has less than half the taught
#: structure. Measured: 12 mm lens, CMD 5×5 at 1/3 mm (tests): good parts 0.90 – 0.99 (the
#: lowest 0.6 mm off the taught place), a bubble or an absorber 0.985, lenses of the same
#: diameter with other radii or plano-convex of another focal length 0.26 – 0.46; not
#: caught: a meniscus 0.76, a plano-convex of the same focal length 0.935 (to a deflection
#: score it is the same lens). Quick suite, CMD/EMD k·σ: lens good parts ≥ 0.83 over every
#: sweep, IOR +3 – 10 % 0.56 – 0.70 (not caught here: with the k·σ threshold dilated by
#: 2 samples a +3 % part passes, +10 % is a list of defects; a limit above 0.72 would
#: reject the gob 4 mm off); gob good parts down to
#: 0.72 (4 mm off, part of it out of the field), its particle part 0.875; headlamp lot
#: −0.11 – 0.62 (too little structure: no check in effect). A margin of 0.1 below the lot
#: called the gob's particle part another part; 0.25 a gob 4 mm off.
STRUCTURE_MATCH = 0.5
#: ... and below the lot's lowest by more than this many times the lot's own disagreement
#: (1 − its lowest match): at 30× lot variation the headlamp's re-taught lot matched
#: itself 0.61 – 0.71 and a good part −0.02.
STRUCTURE_LOT_FACTOR = 3.0


def structure_match(score: np.ndarray, mean: np.ndarray, envelope: np.ndarray,
                    mask: np.ndarray) -> float | None:
    """How well a part's score image has the taught structure: the normalised
    cross-correlation of ``min(score, envelope)`` with ``mean`` over ``mask``.

    Parameters
    ----------
    score, mean, envelope : ndarray, shape (H, W)
        The part's score, the taught mean and maximum envelope, in one frame.
    mask : ndarray of bool, shape (H, W)
        The judged area.

    Returns
    -------
    float in [-1, 1], or None where the mask has fewer than 16 samples or either image
    is flat over it.
    """
    m = np.asarray(mask, bool)
    if int(m.sum()) < 16:
        return None
    s = np.minimum(np.asarray(score, np.float64), np.asarray(envelope, np.float64))[m]
    return normalised_correlation(s, np.asarray(mean, np.float64)[m])


def _judged(processed: Any, recipe: Any, pose: Pose) -> np.ndarray:
    """The samples of ``processed`` judged at ``pose``: its part mask with the recipe's
    masks drawn where the part lies (:func:`station.decide.inspectable_mask`); bool (H, W)."""
    from station.decide import inspectable_mask  # decide imports this module

    return inspectable_mask(np.asarray(processed.mask, bool), processed.x_mm, processed.y_mm,
                            recipe.masks, pose=pose,
                            reach_px=int(getattr(processed, "reach_px", 0)),
                            close_gaps=bool(getattr(processed, "mask_gaps", False)))


def _scale_spec(recipe: Any) -> bool:
    spec = getattr(recipe, "registration", None)
    return True if spec is None else bool(spec.scale)


def _outline_pose(reference: Outline, reference_mask: np.ndarray, outline: Outline,
                  mask: np.ndarray, recipe: Any) -> Pose:
    """The pose of a part's outline (``outline`` of ``mask``) against the reference: shift,
    rotation and, where the recipe registers it, size — left at 1 along an axis the field's
    border may bias (:func:`_uncut_scale`, judged on the reference, the part and the
    reference placed on the part without its scale)."""
    pose = estimate_pose(reference, outline, scale=_scale_spec(recipe))
    if not pose.scaled:
        return pose
    placed = move_mask(reference_mask, replace(pose, scale=(1.0, 1.0)))
    return _uncut_scale(pose, reference_mask, mask, placed)


def _uncut_scale(pose: Pose, *masks: np.ndarray) -> Pose:
    """``pose`` with the scale the field's border may bias left at 1.

    A cut outline's spread is not the part's: where any of ``masks`` comes near the
    border, only an elongated part's width is kept — when the cut falls across its
    length (a bar cut at its ends keeps its width; a disc cut at its side does not).
    """
    if not pose.scaled:
        return pose
    shape = masks[0].shape
    rows = np.zeros(shape, bool)
    rows[:_EDGE_PX], rows[-_EDGE_PX:] = True, True
    cols = np.zeros(shape, bool)
    cols[:, :_EDGE_PX], cols[:, -_EDGE_PX:] = True, True
    cut_rows = any(bool((m & rows).any()) for m in masks)  # top or bottom
    cut_cols = any(bool((m & cols).any()) for m in masks)  # left or right
    if not (cut_rows or cut_cols):
        return pose
    major_down_rows = abs(math.sin(pose.axis_rad)) >= abs(math.cos(pose.axis_rad))
    round_outline = pose.scale[0] == pose.scale[1]
    width_kept = not round_outline and (
        (cut_rows and not cut_cols and major_down_rows)
        or (cut_cols and not cut_rows and not major_down_rows))
    return replace(pose, scale=(1.0, pose.scale[1] if width_kept else 1.0))


def _pitch(x_mm: np.ndarray, y_mm: np.ndarray) -> tuple[float, float]:
    dx = float(np.mean(np.diff(x_mm))) if np.size(x_mm) > 1 else 1.0
    dy = float(np.mean(np.diff(y_mm))) if np.size(y_mm) > 1 else 1.0
    return dx, dy


def _registrable(recipe: Any) -> bool:
    spec = getattr(recipe, "registration", None)
    masks = getattr(recipe, "masks", None)
    return (spec is None or spec.enabled) and masks is not None and masks.object_only \
        and masks.part == "auto"


class TeachLot:
    """Per-pixel mean, σ and maximum of good parts' scores in the reference frame.

    Feed every good part's :class:`~station.methods.base.Processed` to :meth:`add`, then
    take :meth:`taught`. Without a usable outline (none found, a given outline, or one
    reaching the field's border) the scores are accumulated where they lie, unmoved, and
    no registration model is stored.
    """

    def __init__(self, recipe: Any) -> None:
        self.recipe = recipe
        self.registrable = _registrable(recipe)  # the recipe registers by the outline
        self.register = self.registrable  # ... and this lot still can
        self.support: np.ndarray | None = None
        self.reference: Outline | None = None
        self.reference_mask: np.ndarray | None = None
        self.poses: list[Pose] = []
        self.outlines: list[Outline] = []
        self.masks: list[np.ndarray] = []
        self.structure: list[float] = []
        self._cut: list[bool] = []  # each part's contact with the field's border
        self.n = 0
        self._mean: np.ndarray | None = None
        self._m2: np.ndarray | None = None
        self._max: np.ndarray | None = None
        # Each good part's score and judged samples (reference frame), for the taught
        # noise level (the residual's high-pass spread, see ``taught``).
        self._residual_parts: list[tuple[np.ndarray, np.ndarray]] = []

    def add(self, processed: Any) -> Pose | None:
        """Accumulate one good part; returns its pose (None when not registered)."""
        score = np.asarray(processed.score, np.float64)
        mask = np.asarray(processed.mask, bool)
        pose = getattr(processed, "pose", None)  # a method that registers itself
        outline = None  # the part's outline, where the recipe registers by it
        if pose is None and self.registrable and mask.any():
            outline = None if mask.all() else describe_outline(mask)
            self._check_lot(outline is None or outline.touches_border)
        if pose is None and self.register:
            if outline is None:
                self.register = False
            else:
                if outline.touches_border:
                    # The taught parts must lie wholly in the field: the reference outline
                    # and the lot's spread are measured on whole outlines.
                    self.register = False
                else:
                    if self.reference is None:
                        self.reference, self.reference_mask = outline, mask.copy()
                    assert self.reference_mask is not None
                    pose = _outline_pose(self.reference, self.reference_mask, outline,
                                         mask, self.recipe)
                    self.outlines.append(outline)
                    self.masks.append(mask.copy())
                    self.poses.append(pose)
        judged = mask  # where this part is judged, in the reference frame
        if self.register and pose is not None and hasattr(processed, "x_mm"):
            # in its own frame, drawn once: the structure match and the support need it
            here = _judged(processed, self.recipe, pose)
            if self._mean is not None and self._max is not None \
                    and score.shape == self._mean.shape:
                self._add_structure(processed, pose, here)
            judged = self._add_support(here, pose)
        elif pose is not None:
            judged = move_image(mask.astype(np.float32), pose, to_reference=True) > 0.5
        if pose is not None:
            score = move_image(score, pose, to_reference=True).astype(np.float64)
        if self._mean is None or self._m2 is None or self._max is None:
            self._mean, self._m2 = np.zeros_like(score), np.zeros_like(score)
            self._max = np.full_like(score, -np.inf)
        elif score.shape != self._mean.shape:
            raise ValueError(f"good part {self.n + 1} gave a {score.shape} image, earlier ones "
                             f"{self._mean.shape}")
        mean, m2 = self._mean, self._m2
        self.n += 1
        delta = score - mean  # Welford: a numerically stable running variance
        mean += delta / self.n
        m2 += delta * (score - mean)
        np.maximum(self._max, score, out=self._max)
        self._residual_parts.append((score.astype(np.float32), judged))
        return pose

    def _check_lot(self, cut: bool) -> None:
        """A lot some of whose parts the field cuts and some not cannot be taught: record
        this part's contact with the field's border (``cut``), raise on a mix.

        A part larger than the field is cut in every teach part (no registration: its
        outline is the field's). A lot whose parts are whole but one is cut was placed
        badly or has parts the field does not hold: its model would silently lose the
        registration (the reference must be whole), so the teach stops and says which.

        Raises
        ------
        ValueError
            This part's contact differs from the parts taught before it.
        """
        self._cut.append(cut)
        if all(self._cut) or not any(self._cut):
            return
        cut_parts = [i + 1 for i, c in enumerate(self._cut) if c]
        whole = [i + 1 for i, c in enumerate(self._cut) if not c]
        raise ValueError(
            f"good part {len(self._cut)}: the scan field's border cuts good part(s) "
            f"{', '.join(map(str, cut_parts))} of the teach lot but not part(s) "
            f"{', '.join(map(str, whole))}; the registered variation model is taught on "
            "parts that all lie wholly inside the field — place good part(s) "
            f"{', '.join(map(str, cut_parts))} again, or enlarge the recipe's field "
            "(acquisition field_mm) to hold the lot's placement and size scatter")

    def _add_structure(self, processed: Any, pose: Pose, judged: np.ndarray) -> None:
        """This part's match against the parts taught before it (in its own frame, over
        ``judged``, where it is judged)."""
        assert self._mean is not None and self._max is not None
        value = structure_match(processed.score, move_image(self._mean, pose),
                                move_image(self._max, pose), judged)
        if value is not None:
            self.structure.append(value)

    def _add_support(self, judged: np.ndarray, pose: Pose) -> np.ndarray:
        """Narrow the taught support to where this good part was judged (``judged``, its
        own frame); returns those samples in the reference frame."""
        judged = move_image(judged.astype(np.float32), pose, to_reference=True) > 0.5
        self.support = judged if self.support is None else self.support & judged
        return judged

    def taught(self) -> dict[str, np.ndarray]:
        """``score_mean``, ``score_std``, ``score_max``, ``score_count`` and, when the lot
        was registered, the reference outline and the lot's spread (``reg_*``)."""
        if self.n < 2 or self._mean is None or self._m2 is None or self._max is None:
            raise ValueError(f"a variation model needs at least 2 good parts, got {self.n}")
        out = {"score_mean": self._mean.astype(np.float32),
               "score_std": np.sqrt(self._m2 / (self.n - 1)).astype(np.float32),
               "score_max": self._max.astype(np.float32),
               "score_count": np.asarray(self.n)}
        noise = self._noise_level()
        if math.isfinite(noise) and noise > 0:
            out["score_noise"] = np.asarray(noise, np.float64)
        if (self.register and self.reference is not None and self.reference_mask is not None
                and len(self.outlines) == self.n):
            residuals = [outline_residual(self.reference_mask, m, p)
                         for m, p in zip(self.masks, self.poses, strict=True)]
            out.update(
                reg_outline=self.reference.to_array(),
                reg_mask=self.reference_mask.astype(np.uint8),
                reg_lot=np.array([[o.diameter_px, o.area_px, r, *p.scale]
                                  for o, r, p in zip(self.outlines, residuals, self.poses,
                                                     strict=True)], np.float64),
            )
            if self.structure:
                out["reg_structure"] = np.array(self.structure, np.float64)
            if self.support is not None:
                out["reg_support"] = self.support.astype(np.uint8)
        return out

    def _noise_level(self) -> float:
        """The taught acquisition noise in the score: the high-pass σ of each good part's
        residual from the lot mean (:func:`pipeline.robust.highpass_sigma`, over the
        samples it was judged on), median over the lot, scaled by √(n/(n−1)) since the
        mean holds the part itself. NaN when it cannot be measured."""
        assert self._mean is not None
        levels = [highpass_sigma(score - self._mean, judged)
                  for score, judged in self._residual_parts]
        levels = [v for v in levels if math.isfinite(v)]
        if len(levels) < 2:
            return float("nan")
        return float(np.median(levels)) * math.sqrt(self.n / (self.n - 1))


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
        (:func:`station.decide.inspectable_mask`), where :func:`register` drew them
        (a part it can judge); None otherwise.
    """

    pose: Pose
    pose_dict: dict[str, Any]
    reason: str | None
    taught: dict[str, Any]
    judged: np.ndarray | None = None


def _band_grown(band: np.ndarray) -> np.ndarray:
    """The border band grown by the judged outline's recession (``_EDGE_PX`` more)."""
    return border_band(band.shape, 2 * _EDGE_PX)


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
        mean, tol = _spread(lot[:, 3 + i], k, _SAMPLES_TOLERANCE / ext)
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


def _outcome(pose: Pose, pose_dict: dict[str, Any], reason: str | None,
             taught: dict[str, Any]) -> Registration:
    """The registration with the taught images moved to a part that can be judged."""
    moved = dict(taught)
    if reason is None and not pose.is_identity():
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
    if ref_arr is None or not _registrable(recipe):
        return None
    mask = np.asarray(processed.mask, bool)
    if not mask.any():
        return None
    spec = recipe.registration
    reference = Outline.from_array(ref_arr)
    part = describe_outline(mask)
    ref_mask = np.asarray(taught["reg_mask"]).astype(bool)
    band = border_band(mask.shape, _EDGE_PX)
    pose = _outline_pose(reference, ref_mask, part, mask, recipe)
    near_edge = bool((mask & band).any())
    if near_edge or bool((move_mask(ref_mask, pose) & band).any()):
        # The centre of what is seen is biased by the cut: match like with like.
        pose = match_outline(ref_mask, mask, pose)
        moved_ref = move_mask(ref_mask, pose)
        near_edge = near_edge or bool((moved_ref & band).any()) \
            or int(moved_ref.sum()) < int(ref_mask.sum())
    dx, dy = _pitch(processed.x_mm, processed.y_mm)
    pose_dict = pose.to_dict((dx, dy))
    pitch = math.sqrt(dx * dy)
    reason = _misplaced(pose_dict, spec)
    lot = np.asarray(taught.get("reg_lot", np.zeros((0, 3))), np.float64)
    lot = lot.reshape(-1, lot.shape[-1] if lot.ndim == 2 else 3)
    if lot.shape[1] == 3:  # taught before the scale was registered: the taught lot had none
        lot = np.hstack([lot, np.ones((lot.shape[0], 2))])
    if reason is None and lot.shape[0]:
        perimeter = outline_perimeter(ref_mask)
        a_mean, a_tol = _spread(lot[:, 1], spec.spread_k, perimeter * _SAMPLES_TOLERANCE)
        d_mean = float(np.mean(lot[:, 0]))
        # the same band as a change of the equivalent diameter: dA = π·d·dd/2
        _, d_tol = _spread(lot[:, 0], spec.spread_k,
                           2.0 * perimeter * _SAMPLES_TOLERANCE / (math.pi * max(d_mean, 1.0)))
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
    out = _outcome(pose, pose_dict, reason, taught)
    if reason is None:
        out.judged = _judged(processed, recipe, pose)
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
    (:attr:`~station.methods.base.Processed.pose`, e.g. the fusion methods' phase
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
    dx, dy = _pitch(processed.x_mm, processed.y_mm)
    pose_dict = pose.to_dict((dx, dy))
    reason = processed.reason if (processed.reason or "").startswith("misplaced") else None
    if reason is None:
        reason = _misplaced(pose_dict, spec)
    return _outcome(pose, pose_dict, reason, taught)

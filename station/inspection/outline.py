"""The pieces the teach lot and the registration share: a part's pose from its outline,
the samples it is judged on at that pose, and how well its score has the taught structure.

:class:`station.inspection.teaching.TeachLot` teaches with them,
:func:`station.inspection.registration.register` registers with them; the model itself is
described in :mod:`station.inspection.registration`.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from pipeline.register import Outline, Pose, estimate_pose, move_mask, normalised_correlation
from station.inspection.masks import inspectable_mask

__all__ = ["EDGE_PX", "MOVED_KEYS", "SAMPLES_TOLERANCE", "STRUCTURE_LOT_FACTOR", "STRUCTURE_MATCH",
           "judged_samples", "outline_pose", "registrable", "sample_pitch", "scales_registered",
           "structure_match", "subsample_registered", "uncut_scale"]

#: Taught images that are moved with the part.
MOVED_KEYS = ("score_mean", "score_std", "score_max", *(f"score_mode_{i}" for i in range(6)))
#: A good part's outline may lie this many samples further out or in, all round, than
#: the taught ones: its sub-sample place (up to half a sample on each side) plus what
#: registration in the plane cannot undo — a tilt out of the plane or the form of the part
#: (a gob tilted 2° shows its end faces: its outline grows by 0.8 mm, 2.4 samples of
#: equivalent diameter). As an area that band is perimeter × width, so an elongated part
#: gets more of it than a disc of the same area (the diameter and area below are of the
#: disc of the outline's area).
SAMPLES_TOLERANCE = 1.5
#: A part whose outline comes this close to the field's border (samples) may be cut by
#: it: where the field's edge cuts a part, the judged outline recedes from the edge (a
#: sample is judged only where its whole beam and its gradient neighbours lie on the part,
#: pipeline.part.beam_inside: one pitch, a beam and one sample), so such a part is told by
#: the overlap of its outline away from the border, not by its diameter or area.
EDGE_PX = 3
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


def judged_samples(processed: Any, recipe: Any, pose: Pose) -> np.ndarray:
    """The samples of ``processed`` judged at ``pose``: its part mask with the recipe's
    masks drawn where the part lies (:func:`station.inspection.masks.inspectable_mask`);
    bool (H, W)."""
    return inspectable_mask(np.asarray(processed.mask, bool), processed.x_mm, processed.y_mm,
                            recipe.masks, pose=pose,
                            reach_px=int(getattr(processed, "reach_px", 0)),
                            close_gaps=bool(getattr(processed, "mask_gaps", False)))


def subsample_registered(recipe: Any) -> bool:
    """The recipe registers to a fraction of a sample (``registration.subsample``)."""
    spec = getattr(recipe, "registration", None)
    return False if spec is None else bool(getattr(spec, "subsample", False))


def scales_registered(recipe: Any) -> bool:
    spec = getattr(recipe, "registration", None)
    return True if spec is None else bool(spec.scale)


def outline_pose(reference: Outline, reference_mask: np.ndarray, outline: Outline,
                  mask: np.ndarray, recipe: Any) -> Pose:
    """The pose of a part's outline (``outline`` of ``mask``) against the reference: shift,
    rotation and, where the recipe registers it, size — left at 1 along an axis the field's
    border may bias (:func:`uncut_scale`, judged on the reference, the part and the
    reference placed on the part without its scale)."""
    pose = estimate_pose(reference, outline, scale=scales_registered(recipe))
    if not pose.scaled:
        return pose
    placed = move_mask(reference_mask, replace(pose, scale=(1.0, 1.0)))
    return uncut_scale(pose, reference_mask, mask, placed)


def uncut_scale(pose: Pose, *masks: np.ndarray) -> Pose:
    """``pose`` with the scale the field's border may bias left at 1.

    A cut outline's spread is not the part's: where any of ``masks`` comes near the
    border, only an elongated part's width is kept — when the cut falls across its
    length (a bar cut at its ends keeps its width; a disc cut at its side does not).
    """
    if not pose.scaled:
        return pose
    shape = masks[0].shape
    rows = np.zeros(shape, bool)
    rows[:EDGE_PX], rows[-EDGE_PX:] = True, True
    cols = np.zeros(shape, bool)
    cols[:, :EDGE_PX], cols[:, -EDGE_PX:] = True, True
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


def sample_pitch(x_mm: np.ndarray, y_mm: np.ndarray) -> tuple[float, float]:
    dx = float(np.mean(np.diff(x_mm))) if np.size(x_mm) > 1 else 1.0
    dy = float(np.mean(np.diff(y_mm))) if np.size(y_mm) > 1 else 1.0
    return dx, dy


def registrable(recipe: Any) -> bool:
    spec = getattr(recipe, "registration", None)
    masks = getattr(recipe, "masks", None)
    return (spec is None or spec.enabled) and masks is not None and masks.object_only \
        and masks.part == "auto"

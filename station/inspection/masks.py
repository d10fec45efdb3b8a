"""Where a part is judged: a method's part mask with the recipe's masks applied (edge margin,
excluded design features drawn where the part lies), on the sample grid in mm.

Shared by the decision (:mod:`station.inspection.decide`) and the registration
(:mod:`station.inspection.registration`), which draws a part's judged samples at its pose.
"""

from __future__ import annotations

import cv2
import numpy as np

from pipeline import segment
from pipeline.register import Pose, reference_coordinates
from station.inspection.recipes import MaskSpec, Region

__all__ = ["inspectable_mask", "pixel_pitch_mm"]


def pixel_pitch_mm(x_mm: np.ndarray, y_mm: np.ndarray) -> tuple[float, float]:
    """(dx, dy) in mm of a uniform grid; 1 mm for a single sample."""
    dx = float(np.mean(np.diff(x_mm))) if x_mm.size > 1 else 1.0
    dy = float(np.mean(np.diff(y_mm))) if y_mm.size > 1 else 1.0
    if dx <= 0 or dy <= 0:
        raise ValueError(f"x_mm and y_mm must increase, got pitch ({dx}, {dy}) mm")
    return dx, dy


def inspectable_mask(
    mask: np.ndarray, x_mm: np.ndarray, y_mm: np.ndarray, spec: MaskSpec,
    pose: Pose | None = None, reach_px: int = 0, close_gaps: bool = False,
) -> np.ndarray:
    """Apply a recipe's masks to a method's part mask; bool (H, W).

    ``pose`` (the part's registration): the excluded design features, drawn for the
    taught part, are drawn where the part lies. ``reach_px`` (the score's reach,
    :attr:`Processed.reach_px`): each excluded zone grows by it, so a sample whose score
    compares it with one inside the zone is not judged either. ``close_gaps``
    (:attr:`Processed.mask_gaps`): the edge margin along the mask's closed outline.
    """
    h, w = mask.shape
    xx, yy = np.meshgrid(x_mm, y_mm)
    if not spec.object_only or spec.part == "field":
        part = np.ones((h, w), bool)
    elif spec.part == "auto":
        part = mask.astype(bool)
    else:  # the recipe draws the outline
        part = _region(spec.part, xx, yy)
    dx, dy = pixel_pitch_mm(x_mm, y_mm)
    margin_px = int(np.ceil(spec.edge_margin_mm / min(dx, dy))) if spec.object_only else 0
    if pose is not None and spec.exclude:
        xx, yy = reference_coordinates(x_mm, y_mm, pose)
    exclude = [_region(region, xx, yy) for region in spec.exclude]
    if reach_px > 0:
        cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
        exclude = [cv2.dilate(m.astype(np.uint8), cross, iterations=int(reach_px)).astype(bool)
                   for m in exclude]
    return segment.inspection_mask(part, edge_margin_px=margin_px, exclude=exclude or None,
                                   close_gaps=close_gaps and spec.part == "auto")


def _region(region: Region, xx: np.ndarray, yy: np.ndarray) -> np.ndarray:
    if region.circle_mm is not None:
        cx, cy, r = region.circle_mm
        return (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
    x0, y0, x1, y1 = region.rect_mm  # type: ignore[misc]
    inside = (xx >= min(x0, x1)) & (xx <= max(x0, x1))
    return inside & (yy >= min(y0, y1)) & (yy <= max(y0, y1))

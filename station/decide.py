"""The common decide step: score image → defects → ISO 10110 tolerance → verdict.

Every method ends in a :class:`~station.methods.base.Processed` score image; this
module turns it into a decision the same way for all of them, so the daemon and
``station inspect`` cannot disagree:

1. the inspectable mask = the method's mask (the part), shrunk by the recipe's
   edge margin (the outline is an intense edge in every light-field image, not
   a defect) minus the recipe's excluded design features;
2. the threshold by the recipe's strategy (fixed, taught k·σ, or the part's own
   robust k·MAD) — or the method's own threshold when it derived one;
3. connected components (``pipeline.segment``) → defects with centre (mm), area
   (mm²), ISO 10110 grade number √area (mm), peak score;
4. the tolerance (:mod:`station.tolerance`) → verdict OK/NOK with a reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from station import tolerance as iso
from station.methods.base import Processed
from station.recipes import MaskSpec, Recipe, ThresholdSpec

__all__ = ["Decision", "decide", "inspectable_mask", "pixel_pitch_mm", "threshold_image"]


@dataclass
class Decision:
    verdict: str
    reason: str | None
    defects: list[dict[str, Any]]
    tolerance: list[dict[str, Any]] = field(default_factory=list)
    threshold: float | None = None
    mask: np.ndarray | None = None
    labels: np.ndarray | None = None

    def content(self) -> dict[str, Any]:
        """The JSON-ready part of a result's content."""
        return {
            "verdict": self.verdict,
            "reason": self.reason,
            "defects": self.defects,
            "tolerance": self.tolerance,
            "threshold": self.threshold,
        }


def pixel_pitch_mm(x_mm: np.ndarray, y_mm: np.ndarray) -> tuple[float, float]:
    """(dx, dy) in mm of a uniform grid; 1 mm for a single sample."""
    dx = float(np.mean(np.diff(x_mm))) if x_mm.size > 1 else 1.0
    dy = float(np.mean(np.diff(y_mm))) if y_mm.size > 1 else 1.0
    if dx <= 0 or dy <= 0:
        raise ValueError(f"x_mm and y_mm must increase, got pitch ({dx}, {dy}) mm")
    return dx, dy


def inspectable_mask(
    mask: np.ndarray, x_mm: np.ndarray, y_mm: np.ndarray, spec: MaskSpec
) -> np.ndarray:
    """Apply a recipe's masks to a method's part mask; bool (H, W)."""
    h, w = mask.shape
    out = mask.astype(bool) if spec.object_only else np.ones((h, w), bool)
    dx, dy = pixel_pitch_mm(x_mm, y_mm)
    if spec.object_only and spec.edge_margin_mm > 0:
        rx = int(np.ceil(spec.edge_margin_mm / dx))
        ry = int(np.ceil(spec.edge_margin_mm / dy))
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * rx + 1, 2 * ry + 1))
        # Pad with "outside" so the part's outline at the image border is eroded too.
        padded = np.pad(out.astype(np.uint8), ((ry, ry), (rx, rx)))
        out = cv2.erode(padded, kernel)[ry : ry + h, rx : rx + w].astype(bool)
    if spec.exclude:
        xx, yy = np.meshgrid(x_mm, y_mm)
        for region in spec.exclude:
            if region.circle_mm is not None:
                cx, cy, r = region.circle_mm
                out &= (xx - cx) ** 2 + (yy - cy) ** 2 > r * r
            else:
                x0, y0, x1, y1 = region.rect_mm  # type: ignore[misc]
                inside = (xx >= min(x0, x1)) & (xx <= max(x0, x1))
                inside &= (yy >= min(y0, y1)) & (yy <= max(y0, y1))
                out &= ~inside
    return out


def threshold_image(
    score: np.ndarray,
    mask: np.ndarray,
    spec: ThresholdSpec,
    taught: dict[str, np.ndarray],
) -> np.ndarray | float:
    """The threshold of ``spec`` for ``score``: a float or a per-pixel (H, W) array.

    Raises
    ------
    ValueError
        When ``sigma`` is asked for without taught statistics, or their shape differs.
    """
    if spec.strategy == "fixed":
        return max(float(spec.value), spec.floor)  # type: ignore[arg-type]
    if spec.strategy == "mad":
        values = score[mask]
        if values.size == 0:
            return float("inf")
        med = float(np.median(values))
        mad = 1.4826 * float(np.median(np.abs(values - med)))
        return max(med + spec.k * mad, spec.floor)
    mean, std = taught.get("score_mean"), taught.get("score_std")
    if mean is None or std is None:
        raise ValueError("threshold strategy 'sigma' needs taught statistics; prepare the recipe")
    if mean.shape != score.shape:
        raise ValueError(
            f"taught statistics have shape {mean.shape} but the score image is {score.shape}; "
            "the acquisition changed since teaching — prepare the recipe again"
        )
    if spec.per_pixel:
        return np.maximum(mean + spec.k * std, spec.floor).astype(np.float32)
    inside = mask if mask.any() else np.ones_like(mask)
    return max(float(np.mean(mean[inside])) + spec.k * float(np.mean(std[inside])), spec.floor)


def _components(
    hot: np.ndarray, score: np.ndarray, x_mm: np.ndarray, y_mm: np.ndarray, min_area_px: int
) -> tuple[list[dict[str, Any]], np.ndarray]:
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(
        hot.astype(np.uint8), connectivity=8
    )
    dx, dy = pixel_pitch_mm(x_mm, y_mm)
    defects: list[dict[str, Any]] = []
    keep = np.zeros(n, np.int32)
    for label in range(1, n):
        area_px = int(stats[label, cv2.CC_STAT_AREA])
        if area_px < min_area_px:
            continue
        ys, xs = np.nonzero(labels == label)
        cx, cy = centroids[label]
        pts = np.column_stack([xs * dx, ys * dy]).astype(np.float32)
        (_, _), (rw, rh), _ = cv2.minAreaRect(pts)
        length = float(max(rw, rh)) + max(dx, dy)
        area_mm2 = area_px * dx * dy
        keep[label] = len(defects) + 1
        defects.append(
            {
                "center_mm": [
                    round(float(np.interp(cx, np.arange(x_mm.size), x_mm)), 4),
                    round(float(np.interp(cy, np.arange(y_mm.size), y_mm)), 4),
                ],
                "center_px": [round(float(cy), 2), round(float(cx), 2)],
                "area_px": area_px,
                "area_mm2": round(area_mm2, 6),
                "grade_mm": round(float(np.sqrt(area_mm2)), 4),
                "length_mm": round(length, 4),
                "width_mm": round(area_mm2 / length, 4),
                "score": float(score[ys, xs].max()),
            }
        )
    return defects, keep[labels]


def decide(processed: Processed, recipe: Recipe, taught: dict[str, np.ndarray]) -> Decision:
    """Judge one processed part by ``recipe``; see the module docstring for the steps."""
    score = np.asarray(processed.score, dtype=np.float32)
    if not np.all(np.isfinite(score[processed.mask])):
        raise ValueError("score image has NaN or infinite values inside the inspectable mask")
    mask = inspectable_mask(processed.mask, processed.x_mm, processed.y_mm, recipe.masks)
    if processed.threshold is not None:
        thr: np.ndarray | float = processed.threshold
    else:
        thr = threshold_image(score, mask, recipe.threshold, taught)
    hot = (score > thr) & mask
    defects, labels = _components(hot, score, processed.x_mm, processed.y_mm, recipe.min_area_px)
    thr_value = float(thr) if np.isscalar(thr) else float(np.median(np.asarray(thr)[mask]))
    for d in defects:
        d["score_ratio"] = round(d["score"] / thr_value, 4) if thr_value > 0 else None
    if processed.reason:
        return Decision("NOK", processed.reason, defects, [], thr_value, mask, labels)
    ok, reason, results = iso.evaluate(recipe.iso_tolerance, defects)
    return Decision(
        "OK" if ok else "NOK", reason, defects, [r.to_dict() for r in results], thr_value, mask,
        labels,
    )

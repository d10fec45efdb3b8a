"""Segmentation and defect measurement on score images (thesis Sec. 6.1.3, ISO 10110 grading).

Every inspection method ends in a scalar score image (gradient norm, Jacobian
norm, fused image ...). This module turns it into defects:

1. *Where to look* — the part's outline is found in each acquisition
   (:func:`find_part`: threshold, largest component, holes filled), so a
   shifted part gets its own mask; a band along the outline (an intense edge
   in every light-field image) and design features taught on a defect-free
   reference (:func:`design_feature_mask`, moved with the part by
   :func:`align_to_part`) are excluded (:func:`inspection_mask`), as the
   thesis masks out "intense edges and design structures" (Fig. 6.6, 6.8).
2. *How high is high* — a threshold: fixed; k·σ from statistics of defect-free
   reference score images, per pixel or global (:func:`reference_statistics`,
   :func:`threshold_sigma`, each pixel's σ floored by the typical taught σ,
   :func:`robust_sigma`, so pixels still by chance in teaching do not fire on
   noise); or robust k·MAD of the image itself (:func:`threshold_mad`).
   :func:`compute_threshold` dispatches by name.
3. *What is a defect* — 8-connected components (OpenCV) of
   ``score > threshold`` inside the mask, each measured in pixels and mm:
   centroid, bounding box, area, ISO 10110 grade number sqrt(area) in mm,
   length/width, peak score (:func:`find_defects`).

Results are frozen dataclasses with ``to_dict()`` for JSON.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from pipeline._validate import as_bool_mask, as_real_array
from pipeline.robust import median_sigma

__all__ = [
    "Defect",
    "PartOutline",
    "ReferenceStatistics",
    "Segmentation",
    "align_to_part",
    "compute_threshold",
    "design_feature_mask",
    "edge_band",
    "find_defects",
    "find_part",
    "inspection_mask",
    "reference_statistics",
    "robust_sigma",
    "threshold_mad",
    "threshold_sigma",
]

def _image(x, name: str) -> np.ndarray:
    return as_real_array(x, name, 2, min_shape=(1, 1))


def _selection(mask, shape: tuple[int, ...]) -> np.ndarray:
    """The pixels ``mask`` selects (all when it is None)."""
    return np.ones(shape, bool) if mask is None else as_bool_mask(mask, "mask", shape)


def _disk(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


# --- thresholds --------------------------------------------------------------------


@dataclass(frozen=True)
class ReferenceStatistics:
    """Per-pixel statistics of score images of defect-free reference parts.

    Attributes
    ----------
    mean, std : ndarray of shape (H, W), float32
        Mean and standard deviation (ddof=1) over the references.
    count : int
        Number of reference images.
    """

    mean: np.ndarray = field(compare=False)
    std: np.ndarray = field(compare=False)
    count: int

    def to_dict(self) -> dict:
        return {
            "count": self.count,
            "shape": list(self.mean.shape),
            "mean_of_mean": float(self.mean.mean()),
            "mean_of_std": float(self.std.mean()),
        }


def reference_statistics(references: Sequence[np.ndarray] | np.ndarray) -> ReferenceStatistics:
    """Mean and spread of defect-free score images, for k·σ thresholds.

    Parameters
    ----------
    references : sequence of arrays (H, W), or an array of shape (R, H, W)
        Score images of R >= 2 defect-free parts (same method, same setup).

    Returns
    -------
    ReferenceStatistics
    """
    stack = np.asarray(references)
    if stack.ndim != 3:
        raise ValueError(
            f"references: expected R score images of shape (H, W) stacked to (R, H, W), "
            f"got shape {stack.shape}"
        )
    stack = as_real_array(stack, "references", 3)
    if stack.shape[0] < 2:
        raise ValueError(
            f"references: got {stack.shape[0]} image(s); a standard deviation needs at least 2 "
            "defect-free parts"
        )
    data = stack.astype(np.float64)
    return ReferenceStatistics(
        mean=data.mean(0).astype(np.float32),
        std=data.std(0, ddof=1).astype(np.float32),
        count=int(stack.shape[0]),
    )


def threshold_sigma(
    stats: ReferenceStatistics,
    k: float,
    *,
    per_pixel: bool = True,
    mask=None,
    floor: float = 0.0,
    sigma_floor: float = 0.0,
) -> np.ndarray | float:
    """k·σ threshold from defect-free references.

    Parameters
    ----------
    stats : ReferenceStatistics
    k : float
        Number of standard deviations above the reference mean.
    per_pixel : bool, optional
        True: a threshold image mean + k·std (H, W), float32, which follows the
        part's nominal structure. False: one number, the mean of ``mean`` plus k
        times the root-mean-square of ``std`` over ``mask``.
    mask : array_like of bool, shape (H, W), optional
        Pixels the global statistics are taken over (default all).
    floor : float, optional
        Lower bound of the threshold (guards against a zero spread).
    sigma_floor : float, optional
        Lower bound of each pixel's σ. A spread estimated from a few references
        scatters widely (with R = 4, one pixel in thirty comes out below a third of its
        true σ), so pixels that happened to be still in teaching would fire on
        ordinary noise; :func:`robust_sigma` of the taught spreads is a natural floor.

    Returns
    -------
    ndarray of shape (H, W) float32, or float
    """
    if not np.isfinite(k) or k < 0:
        raise ValueError(f"k must be a finite number >= 0, got {k!r}")
    if not np.isfinite(sigma_floor) or sigma_floor < 0:
        raise ValueError(f"sigma_floor must be a finite number >= 0, got {sigma_floor!r}")
    std = np.maximum(stats.std, np.float32(sigma_floor))
    if per_pixel:
        return np.maximum(stats.mean + np.float32(k) * std, np.float32(floor))
    sel = _selection(mask, stats.mean.shape)
    if not sel.any():
        raise ValueError("mask: is empty; no pixels to take global statistics over")
    mean = float(stats.mean[sel].astype(np.float64).mean())
    # Pool the variance (not the std) so the global sigma is a proper RMS spread.
    sigma = float(np.sqrt(np.mean(std[sel].astype(np.float64) ** 2)))
    return max(mean + k * sigma, float(floor))


def robust_sigma(stats: ReferenceStatistics, *, mask=None) -> float:
    """The typical taught spread: the median of the per-pixel σ over ``mask``.

    Robust to the few pixels of strong structure (edges, features) whose σ is large,
    and to the many that happened to be still; the σ floor of :func:`threshold_sigma`
    is a multiple of it. 0 for an empty mask.
    """
    sel = _selection(mask, stats.std.shape)
    return float(np.median(stats.std[sel])) if sel.any() else 0.0


def threshold_mad(score, k: float, *, mask=None, floor: float = 0.0) -> float:
    """Robust threshold median + k·1.4826·MAD of the score image itself.

    Parameters
    ----------
    score : array_like of shape (H, W)
    k : float
        Number of robust standard deviations above the median.
    mask : array_like of bool, shape (H, W), optional
        Pixels the statistics are taken over (the inspectable part).
    floor : float, optional
        Lower bound of the threshold.

    Returns
    -------
    float
        ``inf`` when the mask is empty (nothing can be detected).

    Notes
    -----
    Defects are few and small, so median and MAD of the part are those of the
    defect-free background; no reference part is needed.
    """
    img = _image(score, "score")
    if not np.isfinite(k) or k < 0:
        raise ValueError(f"k must be a finite number >= 0, got {k!r}")
    sel = _selection(mask, img.shape)
    values = img[sel].astype(np.float64)
    if values.size == 0:
        return float("inf")
    med, mad = median_sigma(values)
    return max(med + k * mad, float(floor))


def compute_threshold(
    score,
    strategy: Literal["fixed", "sigma", "mad"],
    *,
    value: float | None = None,
    k: float = 5.0,
    reference: ReferenceStatistics | None = None,
    per_pixel: bool = True,
    mask=None,
    floor: float = 0.0,
    sigma_floor: float = 0.0,
) -> np.ndarray | float:
    """Threshold for ``score`` by strategy name (see the module docstring).

    Parameters
    ----------
    score : array_like of shape (H, W)
    strategy : {"fixed", "sigma", "mad"}
    value : float, optional
        The threshold for "fixed".
    k : float, optional
        Multiplier for "sigma" and "mad" (default 5, the Rose criterion's level).
    reference : ReferenceStatistics, optional
        Needed by "sigma"; its shape must equal the score's.
    per_pixel, mask, floor, sigma_floor
        As in :func:`threshold_sigma` / :func:`threshold_mad`.

    Returns
    -------
    float or ndarray of shape (H, W)
    """
    img = _image(score, "score")
    if strategy == "fixed":
        if value is None or not np.isfinite(value):
            raise ValueError(f"strategy 'fixed' needs a finite value, got {value!r}")
        return max(float(value), float(floor))
    if strategy == "mad":
        return threshold_mad(img, k, mask=mask, floor=floor)
    if strategy == "sigma":
        if reference is None:
            raise ValueError(
                "strategy 'sigma' needs reference statistics of defect-free parts "
                "(pipeline.segment.reference_statistics)"
            )
        if reference.mean.shape != img.shape:
            raise ValueError(
                f"reference statistics have shape {reference.mean.shape}, the score image "
                f"{img.shape}; teach the references with the same acquisition settings"
            )
        return threshold_sigma(reference, k, per_pixel=per_pixel, mask=mask, floor=floor,
                               sigma_floor=sigma_floor)
    raise ValueError(f"strategy must be 'fixed', 'sigma' or 'mad', got {strategy!r}")


# --- where to look -----------------------------------------------------------------


@dataclass(frozen=True)
class PartOutline:
    """The part as found in one acquisition.

    Attributes
    ----------
    mask : ndarray of bool, shape (H, W)
        Pixels of the part (holes filled).
    centroid_px : (float, float)
        (row, column) of the mask's centre of area.
    bbox_px : (int, int, int, int)
        (top, left, bottom, right), bottom/right exclusive.
    area_px : int
    """

    mask: np.ndarray = field(compare=False)
    centroid_px: tuple[float, float]
    bbox_px: tuple[int, int, int, int]
    area_px: int

    def to_dict(self) -> dict:
        return {
            "centroid_px": list(self.centroid_px),
            "bbox_px": list(self.bbox_px),
            "area_px": self.area_px,
        }


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    # Flood the background from a padded border: whatever stays unflooded and
    # is not part is a hole (an inclusion, a dark design feature) -> part.
    h, w = mask.shape
    padded = np.zeros((h + 2, w + 2), np.uint8)
    padded[1:-1, 1:-1] = mask
    flood = padded.copy()
    cv2.floodFill(flood, np.zeros((h + 4, w + 4), np.uint8), (0, 0), 2)
    return flood[1:-1, 1:-1] != 2


def _outline(mask: np.ndarray) -> PartOutline:
    ys, xs = np.nonzero(mask)
    return PartOutline(
        mask=mask,
        centroid_px=(float(ys.mean()), float(xs.mean())),
        bbox_px=(int(ys.min()), int(xs.min()), int(ys.max()) + 1, int(xs.max()) + 1),
        area_px=int(ys.size),
    )


def find_part(
    image,
    *,
    level: float | None = None,
    polarity: Literal["auto", "bright", "dark"] = "auto",
) -> PartOutline:
    """Find the part in one image (its outline and filled interior).

    Parameters
    ----------
    image : array_like of shape (H, W)
        An image in which the part differs from the empty field: the
        scanner's intensity or undeflected-bin image, a bright-field image,
        or a method's own part mask (bool).
    level : float, optional
        Threshold between part and background; default Otsu's.
    polarity : {"auto", "bright", "dark"}, optional
        Whether the part is brighter or darker than the background; "auto"
        takes the class that covers less of the image border as the part.

    Returns
    -------
    PartOutline
        The largest connected component, holes filled.

    Raises
    ------
    ValueError
        A constant image, or no part found.
    """
    img = _image(image if np.asarray(image).dtype != bool else np.asarray(image, np.uint8), "image")
    data = img.astype(np.float64)
    lo, hi = float(data.min()), float(data.max())
    if hi <= lo:
        raise ValueError(f"image: is constant ({lo!r}); no part can be told from the background")
    if level is None:
        scaled = np.round((data - lo) / (hi - lo) * 255).astype(np.uint8)
        otsu, _ = cv2.threshold(scaled, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
        level = lo + (otsu + 0.5) / 255 * (hi - lo)
    bright = data > level
    if polarity == "auto":
        border = np.concatenate([bright[0], bright[-1], bright[:, 0], bright[:, -1]])
        polarity = "dark" if border.mean() > 0.5 else "bright"
    elif polarity not in ("bright", "dark"):
        raise ValueError(f"polarity must be 'auto', 'bright' or 'dark', got {polarity!r}")
    part = bright if polarity == "bright" else ~bright
    n, labels, stats, _ = cv2.connectedComponentsWithStats(part.astype(np.uint8), connectivity=8)
    if n < 2:
        raise ValueError(f"no part found at level {level:.6g} ({polarity} part)")
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return _outline(_fill_holes(labels == largest))


def align_to_part(mask, reference: PartOutline, part: PartOutline) -> np.ndarray:
    """Move a mask taught on a reference part to where the current part lies.

    Parameters
    ----------
    mask : array_like of bool, shape (H, W)
        E.g. design features found on the reference (:func:`design_feature_mask`).
    reference, part : PartOutline
        The reference part (when ``mask`` was made) and the current one.

    Returns
    -------
    ndarray of bool, shape (H, W)
        ``mask`` translated by the shift between the parts' centroids (nearest
        pixel; rotations are not modelled), cut to the current part.
    """
    m = as_bool_mask(mask, "mask", reference.mask.shape)
    if part.mask.shape != m.shape:
        raise ValueError(f"part: shape {part.mask.shape} differs from the mask's {m.shape}")
    dy = round(part.centroid_px[0] - reference.centroid_px[0])
    dx = round(part.centroid_px[1] - reference.centroid_px[1])
    out = np.zeros_like(m)
    h, w = m.shape
    src = m[max(0, -dy) : h - max(0, dy), max(0, -dx) : w - max(0, dx)]
    out[max(0, dy) : max(0, dy) + src.shape[0], max(0, dx) : max(0, dx) + src.shape[1]] = src
    return out & part.mask


def edge_band(part_mask, margin_px: int, *, close_gaps: bool = False) -> np.ndarray:
    """Band of ``margin_px`` pixels inside the part's outline (its intense edge).

    Parameters
    ----------
    part_mask : array_like of bool, shape (H, W)
    margin_px : int
        Band width; 0 gives an empty band.
    close_gaps : bool, optional
        The mask is a set of judgeable pixels with gaps inside the part (the inverse light
        field's clearly lit pixels, a maze), not the part's outline: gaps narrower than
        twice the band are closed before the band is drawn, so only the outline of the
        region is left out and the pixels round a gap stay judged. Off (default), every
        edge of the mask is an edge — a gap in a part mask marks where the method's
        signal fails, and its surroundings are as unreliable as the part's edge.

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    part = np.asarray(part_mask).astype(bool)
    if part.ndim != 2:
        raise ValueError(f"part_mask: expected (H, W), got shape {part.shape}")
    if margin_px < 0:
        raise ValueError(f"margin_px must be >= 0, got {margin_px}")
    if margin_px == 0:
        return np.zeros_like(part)
    # Pad with background so a part cut by the image border is eroded there too (and the
    # closing does not reach across the border).
    pad = 2 * margin_px
    padded = np.pad(part.astype(np.uint8), pad)
    disk = _disk(margin_px)
    outline = cv2.morphologyEx(padded, cv2.MORPH_CLOSE, disk) if close_gaps else padded
    core = cv2.erode(outline, disk)[pad:-pad, pad:-pad]
    return part & ~core.astype(bool)


def design_feature_mask(
    reference_scores: Sequence[np.ndarray] | np.ndarray,
    *,
    k: float = 5.0,
    dilate_px: int = 1,
    mask=None,
) -> np.ndarray:
    """Pixels where a defect-free part's score is high by design (edges, features).

    Parameters
    ----------
    reference_scores : array (H, W), sequence of arrays (H, W) or array (R, H, W)
        Score images of defect-free parts.
    k : float, optional
        A pixel is a design feature where the largest reference score exceeds
        median + k·1.4826·MAD (statistics over ``mask``).
    dilate_px : int, optional
        Grow the features by this many pixels (they blur with alignment jitter).
    mask : array_like of bool, shape (H, W), optional
        The part; features are only looked for inside it.

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    stack = np.asarray(reference_scores)
    if stack.ndim == 2:
        stack = stack[None]
    stack = as_real_array(stack, "reference_scores", 3, min_shape=(1, 1, 1))
    peak = stack.max(0)
    sel = _selection(mask, peak.shape)
    thr = threshold_mad(peak, k, mask=sel)
    out = (peak > thr) & sel
    if dilate_px > 0 and out.any():
        out = cv2.dilate(out.astype(np.uint8), _disk(dilate_px)).astype(bool) & sel
    return out


def inspection_mask(part_mask, *, edge_margin_px: int = 0, exclude=None,
                    close_gaps: bool = False) -> np.ndarray:
    """Inspectable pixels: the part minus its edge band minus excluded features.

    Parameters
    ----------
    part_mask : array_like of bool, shape (H, W)
        E.g. ``find_part(...).mask`` or a simulator's ``object_mask``.
    edge_margin_px : int, optional
        Width of the band along the outline that is left out.
    exclude : array_like of bool, shape (H, W), or sequence of them, optional
        Design features and other regions not to inspect.
    close_gaps : bool, optional
        The edge band along the closed outline of a patchy mask (:func:`edge_band`).

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    part = np.asarray(part_mask).astype(bool)
    out = part & ~edge_band(part, edge_margin_px, close_gaps=close_gaps)
    if exclude is not None:
        masks = [exclude] if np.asarray(exclude).ndim == 2 else list(exclude)
        for m in masks:
            out &= ~as_bool_mask(m, "exclude", part.shape)
    return out


# --- defects -----------------------------------------------------------------------


@dataclass(frozen=True)
class Defect:
    """One connected component of above-threshold score.

    Attributes
    ----------
    label : int
        Its value in ``Segmentation.labels``.
    centroid_px : (float, float)
        (row, column) centre of area.
    center_mm : (float, float)
        (x, y) of the centroid in mm (interpolated in ``x_mm``, ``y_mm``).
    bbox_px : (int, int, int, int)
        (top, left, bottom, right), bottom/right exclusive (numpy slices).
    area_px : int
    area_mm2 : float
        Sum of the pixels' cell areas.
    grade_mm : float
        ISO 10110 grade number: sqrt(area_mm2).
    length_mm, width_mm : float
        Longer side of the minimum-area rectangle (plus one pixel pitch) and
        area / length: scratches are long and thin.
    peak_score : float
        Maximum score in the component.
    peak_px : (int, int)
        (row, column) of the peak.
    """

    label: int
    centroid_px: tuple[float, float]
    center_mm: tuple[float, float]
    bbox_px: tuple[int, int, int, int]
    area_px: int
    area_mm2: float
    grade_mm: float
    length_mm: float
    width_mm: float
    peak_score: float
    peak_px: tuple[int, int]

    def to_dict(self) -> dict:
        return {
            "label": self.label,
            "centroid_px": list(self.centroid_px),
            "center_mm": list(self.center_mm),
            "bbox_px": list(self.bbox_px),
            "area_px": self.area_px,
            "area_mm2": self.area_mm2,
            "grade_mm": self.grade_mm,
            "length_mm": self.length_mm,
            "width_mm": self.width_mm,
            "score": self.peak_score,
            "peak_px": list(self.peak_px),
        }


@dataclass(frozen=True)
class Segmentation:
    """Defects found in one score image.

    Attributes
    ----------
    defects : tuple of Defect
        Sorted by decreasing peak score.
    labels : ndarray of int32, shape (H, W)
        0 background; ``defects[i].label`` marks defect i's pixels.
    threshold : float or ndarray (H, W)
        The threshold used.
    mask : ndarray of bool, shape (H, W)
        The inspected pixels.
    """

    defects: tuple[Defect, ...]
    labels: np.ndarray = field(compare=False)
    threshold: float | np.ndarray = field(compare=False)
    mask: np.ndarray = field(compare=False)

    def to_dict(self) -> dict:
        thr = self.threshold
        if np.ndim(thr):
            summary = float(np.median(np.asarray(thr)[self.mask])) if self.mask.any() else None
        else:
            summary = float(thr)
        return {"defects": [d.to_dict() for d in self.defects], "threshold": summary}


def _coordinates(axis_mm, size: int, name: str) -> np.ndarray:
    if axis_mm is None:
        return np.arange(size, dtype=np.float64)
    c = np.asarray(axis_mm, dtype=np.float64)
    if c.shape != (size,):
        raise ValueError(f"{name}: expected shape ({size},) matching the image, got {c.shape}")
    if size > 1 and not np.all(np.diff(c) > 0):
        raise ValueError(f"{name}: coordinates must increase strictly")
    return c


def _cell_sizes(c: np.ndarray, other: np.ndarray) -> np.ndarray:
    if c.size > 1:
        return np.abs(np.gradient(c))
    # One sample along this axis: borrow the pitch of the other axis (square pixels).
    pitch = float(np.abs(np.gradient(other)).mean()) if other.size > 1 else 1.0
    return np.full(c.size, pitch)


def find_defects(
    score,
    threshold,
    *,
    mask=None,
    x_mm=None,
    y_mm=None,
    min_area_px: int = 1,
    connectivity: Literal[4, 8] = 8,
) -> Segmentation:
    """Connected components of ``score > threshold`` inside ``mask``, measured.

    Parameters
    ----------
    score : array_like of shape (H, W)
        Score image (finite inside ``mask``).
    threshold : float or array_like of shape (H, W)
        From :func:`compute_threshold`.
    mask : array_like of bool, shape (H, W), optional
        Inspectable pixels (:func:`inspection_mask`); default all.
    x_mm : array_like of shape (W,), optional
        Column coordinates in mm, increasing; default pixel indices.
    y_mm : array_like of shape (H,), optional
        Row coordinates in mm, increasing; default pixel indices.
    min_area_px : int, optional
        Smaller components are dropped (single hot pixels of noise).
    connectivity : {4, 8}, optional

    Returns
    -------
    Segmentation

    Examples
    --------
    >>> import numpy as np
    >>> s = np.zeros((20, 30), np.float32); s[5:8, 10:14] = 3.0
    >>> seg = find_defects(s, 1.0, x_mm=np.arange(30) * 0.1, y_mm=np.arange(20) * 0.1)
    >>> d = seg.defects[0]
    >>> d.area_px, round(d.area_mm2, 4), round(d.grade_mm, 4), d.bbox_px
    (12, 0.12, 0.3464, (5, 10, 8, 14))
    """
    img = np.asarray(score)
    if img.ndim != 2 or img.dtype.kind not in "fiu":
        raise ValueError(
            f"score: expected a real 2-D array (H, W), got dtype {img.dtype}, shape {img.shape}"
        )
    H, W = img.shape
    sel = _selection(mask, (H, W))
    if img.dtype.kind == "f" and not np.isfinite(img[sel]).all():
        raise ValueError("score: has NaN or infinite values inside the mask")
    thr = threshold
    if np.ndim(thr) == 0:
        thr = float(thr)
        if np.isnan(thr):
            raise ValueError("threshold: is NaN")
    else:
        thr = as_real_array(thr, "threshold", 2)
        if thr.shape != (H, W):
            raise ValueError(f"threshold: shape {thr.shape} differs from the score's {(H, W)}")
    if connectivity not in (4, 8):
        raise ValueError(f"connectivity must be 4 or 8, got {connectivity!r}")
    if min_area_px < 1:
        raise ValueError(f"min_area_px must be >= 1, got {min_area_px}")
    xs_mm = _coordinates(x_mm, W, "x_mm")
    ys_mm = _coordinates(y_mm, H, "y_mm")
    cell_w = _cell_sizes(xs_mm, ys_mm)
    cell_h = _cell_sizes(ys_mm, xs_mm)

    hot = (img > thr) & sel
    n, raw, stats, centroids = cv2.connectedComponentsWithStats(
        hot.astype(np.uint8), connectivity=connectivity
    )
    found = []
    for label in range(1, n):
        area_px = int(stats[label, cv2.CC_STAT_AREA])
        if area_px < min_area_px:
            continue
        left, top = int(stats[label, cv2.CC_STAT_LEFT]), int(stats[label, cv2.CC_STAT_TOP])
        w, h = int(stats[label, cv2.CC_STAT_WIDTH]), int(stats[label, cv2.CC_STAT_HEIGHT])
        # Work inside the bounding box: O(component), not O(image), per defect.
        ry, rx = np.nonzero(raw[top : top + h, left : left + w] == label)
        rows, cols = ry + top, rx + left
        values = img[rows, cols]
        ipk = int(np.argmax(values))
        area_mm2 = float(np.sum(cell_h[rows] * cell_w[cols]))
        cx, cy = centroids[label]
        pts = np.column_stack([xs_mm[cols], ys_mm[rows]]).astype(np.float32)
        (_, _), (rw, rh), _ = cv2.minAreaRect(pts)
        length = float(max(rw, rh)) + float(max(cell_w[cols].mean(), cell_h[rows].mean()))
        found.append(
            (
                float(values[ipk]),
                label,
                dict(
                    centroid_px=(float(cy), float(cx)),
                    center_mm=(
                        float(np.interp(cx, np.arange(W), xs_mm)),
                        float(np.interp(cy, np.arange(H), ys_mm)),
                    ),
                    bbox_px=(top, left, top + h, left + w),
                    area_px=area_px,
                    area_mm2=area_mm2,
                    grade_mm=float(np.sqrt(area_mm2)),
                    length_mm=length,
                    width_mm=area_mm2 / length,
                    peak_score=float(values[ipk]),
                    peak_px=(int(rows[ipk]), int(cols[ipk])),
                ),
            )
        )
    found.sort(key=lambda t: -t[0])
    labels = np.zeros((H, W), np.int32)
    defects = []
    relabel = np.zeros(n, np.int32)
    for new, (_, old, props) in enumerate(found, start=1):
        relabel[old] = new
        defects.append(Defect(label=new, **props))  # type: ignore[arg-type]
    if n > 1:
        labels = relabel[raw]
    return Segmentation(defects=tuple(defects), labels=labels, threshold=thr, mask=sel)

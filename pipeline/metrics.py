"""Image-quality and detection metrics: CNR (thesis Eq. 6.19), the Rose criterion, matching.

The thesis rates every inspection image by the peak contrast-to-noise ratio of
each defect, CNR = |s~ - mu^| / sigma^ (Eq. 6.19): s~ the maximum score inside
the defect, mu^ and sigma^ the mean and standard deviation of a defect-free
region near the defect. ``background_ring`` builds that region the same way
for every method: a ring around the defect, a gap away from it, without other
defects and without pixels outside the inspectable part, so methods are
compared on equal terms. By the Rose criterion a CNR of at least 5 is needed
for reliable detection.

``match_detections`` scores a detector at object level: a ground-truth defect
counts as found when a detected component touches it (within a tolerance of a
few pixels), a detected component that touches no ground truth is a false
detection.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from pipeline._validate import as_bool_mask, as_real_array

__all__ = [
    "ROSE_CNR",
    "MatchResult",
    "background_ring",
    "cnr",
    "cnr_of_defects",
    "match_detections",
    "meets_rose_criterion",
]

#: Rose criterion: the CNR a defect needs for reliable detection.
ROSE_CNR = 5.0


def cnr(image, defect_mask, background_mask) -> float:
    """Peak contrast-to-noise ratio of one defect (Eq. 6.19).

    Parameters
    ----------
    image : array_like of shape (H, W)
        Inspection (score) image, real and finite inside both masks.
    defect_mask : array_like of bool, shape (H, W)
        Pixels covered by the defect (at least one).
    background_mask : array_like of bool, shape (H, W)
        Defect-free pixels near the defect (at least two), e.g. from
        :func:`background_ring`.

    Returns
    -------
    float
        |max(image[defect]) - mean(image[background])| / std(image[background]),
        the standard deviation with ``ddof=1``. ``inf`` when the background is
        perfectly flat and the peak differs from it, 0 when both are equal.

    Examples
    --------
    >>> import numpy as np
    >>> img = np.array([[0., 1., 0., 1.], [0., 1., 0., 9.]])
    >>> d = np.zeros((2, 4), bool); d[1, 3] = True
    >>> round(cnr(img, d, ~d), 4)   # (9 - 3/7) / std of [0,1,0,1,0,1,0]
    16.0357
    """
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype.kind not in "fiu":
        raise ValueError(f"image: expected a real 2-D array (H, W), got {img.dtype} {img.shape}")
    d = as_bool_mask(defect_mask, "defect_mask", img.shape)
    b = as_bool_mask(background_mask, "background_mask", img.shape)
    if not d.any():
        raise ValueError("defect_mask: is empty; the CNR needs at least one defect pixel")
    if np.count_nonzero(b) < 2:
        raise ValueError(
            f"background_mask: has {np.count_nonzero(b)} pixel(s); the CNR needs at least 2 "
            "to estimate a standard deviation (widen the ring)"
        )
    if (d & b).any():
        raise ValueError(
            "defect_mask and background_mask overlap; the background must be defect-free"
        )
    peak_values = img[d].astype(np.float64)
    bg = img[b].astype(np.float64)
    if not (np.isfinite(peak_values).all() and np.isfinite(bg).all()):
        raise ValueError("image: has NaN or infinite values inside the defect or background mask")
    contrast = abs(float(peak_values.max()) - float(bg.mean()))
    sigma = float(bg.std(ddof=1))
    if sigma == 0.0:
        return 0.0 if contrast == 0.0 else float("inf")
    return contrast / sigma


def meets_rose_criterion(value: float, *, threshold: float = ROSE_CNR) -> bool:
    """Whether a CNR satisfies the Rose criterion (CNR >= 5 by default)."""
    return bool(value >= threshold)


def _disk(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def _dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    if radius <= 0:
        return mask.copy()
    return cv2.dilate(mask.astype(np.uint8), _disk(radius)).astype(bool)


def background_ring(
    defect_mask,
    *,
    gap_px: int = 2,
    width_px: int = 6,
    valid_mask=None,
    exclude_mask=None,
    min_pixels: int = 30,
    max_width_px: int = 60,
) -> np.ndarray:
    """Defect-free ring near a defect, the background region of Eq. 6.19.

    Parameters
    ----------
    defect_mask : array_like of bool, shape (H, W)
        The defect whose background is wanted.
    gap_px : int, optional
        Pixels left out around the defect (its blurred flanks are not background).
    width_px : int, optional
        Ring width beyond the gap, in pixels.
    valid_mask : array_like of bool, shape (H, W), optional
        Pixels that may be used (e.g. the inspectable part); default all.
    exclude_mask : array_like of bool, shape (H, W), optional
        Pixels never used, e.g. the union of the other defects; they are
        grown by ``gap_px`` like the defect itself.
    min_pixels : int, optional
        If the ring has fewer usable pixels, it is widened step by step.
    max_width_px : int, optional
        Widest ring tried before giving up.

    Returns
    -------
    ndarray of bool, shape (H, W)

    Raises
    ------
    ValueError
        Empty defect, mismatching shapes, or no ring of ``min_pixels`` usable
        pixels within ``max_width_px``.
    """
    d = np.asarray(defect_mask)
    if d.ndim != 2:
        raise ValueError(f"defect_mask: expected (H, W), got shape {d.shape}")
    d = as_bool_mask(d, "defect_mask", d.shape)
    if not d.any():
        raise ValueError("defect_mask: is empty; no ring can be built around it")
    if gap_px < 0 or width_px < 1 or min_pixels < 2 or max_width_px < width_px:
        raise ValueError(
            f"need gap_px >= 0, 1 <= width_px <= max_width_px and min_pixels >= 2; got "
            f"gap_px={gap_px}, width_px={width_px}, max_width_px={max_width_px}, "
            f"min_pixels={min_pixels}"
        )
    usable = (
        np.ones(d.shape, bool)
        if valid_mask is None
        else as_bool_mask(valid_mask, "valid_mask", d.shape)
    )
    if exclude_mask is not None:
        usable = usable & ~_dilate(as_bool_mask(exclude_mask, "exclude_mask", d.shape), gap_px)
    inner = _dilate(d, gap_px)
    width = width_px
    while True:
        ring = _dilate(d, gap_px + width) & ~inner & usable
        count = int(np.count_nonzero(ring))
        if count >= min_pixels:
            return ring
        if width >= max_width_px:
            raise ValueError(
                f"background ring: only {count} usable pixel(s) within {gap_px + width} px of the "
                f"defect, need {min_pixels}; the defect is surrounded by excluded pixels "
                "(pass a larger max_width_px or a looser valid_mask)"
            )
        width = min(max_width_px, width * 2)


def cnr_of_defects(
    image,
    defect_masks: Sequence[np.ndarray] | np.ndarray,
    *,
    valid_mask=None,
    gap_px: int = 2,
    width_px: int = 6,
    min_pixels: int = 30,
) -> list[float]:
    """CNR (Eq. 6.19) of each ground-truth defect against its own background ring.

    Parameters
    ----------
    image : array_like of shape (H, W)
    defect_masks : sequence of bool arrays (H, W), or an array of shape (D, H, W)
        One mask per defect; every other defect is excluded from a ring.
    valid_mask : array_like of bool, shape (H, W), optional
        Inspectable pixels (the part minus masked design features).
    gap_px, width_px, min_pixels : int, optional
        As in :func:`background_ring`.

    Returns
    -------
    list of float
        One CNR per defect, in input order; ``nan`` for a defect with no pixel
        inside ``valid_mask`` (it cannot be seen there).
    """
    img = as_real_array(image, "image", 2)
    masks = [as_bool_mask(m, "defect_masks[i]", img.shape) for m in defect_masks]
    union = np.zeros(img.shape, bool)
    for m in masks:
        union |= m
    valid = (
        np.ones(img.shape, bool)
        if valid_mask is None
        else as_bool_mask(valid_mask, "valid_mask", img.shape)
    )
    out: list[float] = []
    for m in masks:
        seen = m & valid
        if not seen.any():
            out.append(float("nan"))
            continue
        others = union & ~m
        ring = background_ring(
            m,
            gap_px=gap_px,
            width_px=width_px,
            valid_mask=valid,
            exclude_mask=others,
            min_pixels=min_pixels,
        )
        out.append(cnr(img, seen, ring))
    return out


@dataclass(frozen=True)
class MatchResult:
    """Object-level agreement of detections with ground truth.

    Attributes
    ----------
    detected : tuple of bool
        Per ground-truth defect (input order): touched by a detection.
    matched_labels : tuple of tuple of int
        Per ground-truth defect: the detection labels that touch it.
    false_labels : tuple of int
        Detection labels that touch no ground-truth defect.
    n_truth, n_detections : int
    """

    detected: tuple[bool, ...]
    matched_labels: tuple[tuple[int, ...], ...]
    false_labels: tuple[int, ...]
    n_truth: int
    n_detections: int

    @property
    def recall(self) -> float:
        """Fraction of ground-truth defects found (1.0 when there are none)."""
        return float(np.mean(self.detected)) if self.n_truth else 1.0

    @property
    def false_detections(self) -> int:
        return len(self.false_labels)

    def to_dict(self) -> dict:
        out = asdict(self)
        out["detected"] = list(self.detected)
        out["matched_labels"] = [list(x) for x in self.matched_labels]
        out["false_labels"] = list(self.false_labels)
        out["recall"] = self.recall
        out["false_detections"] = self.false_detections
        return out


def match_detections(
    detections,
    truth_masks: Sequence[np.ndarray] | np.ndarray,
    *,
    tolerance_px: int = 1,
) -> MatchResult:
    """Match detected components to ground-truth defect masks.

    Parameters
    ----------
    detections : array_like of shape (H, W)
        Either a label image (int, 0 = background, e.g. ``Segmentation.labels``)
        or a bool mask, which is split into 8-connected components.
    truth_masks : sequence of bool arrays (H, W), or an array (D, H, W)
        One mask per ground-truth defect.
    tolerance_px : int, optional
        A detection within this many pixels of a defect still touches it
        (defect masks and score blobs rarely align to the pixel).

    Returns
    -------
    MatchResult
    """
    det = np.asarray(detections)
    if det.ndim != 2:
        raise ValueError(f"detections: expected (H, W), got shape {det.shape}")
    if det.dtype == bool:
        _, labels = cv2.connectedComponents(det.astype(np.uint8), connectivity=8)
    elif det.dtype.kind in "iu":
        labels = det.astype(np.int64)
        if labels.size and labels.min() < 0:
            raise ValueError("detections: label image has negative labels")
    else:
        raise ValueError(f"detections: expected bool mask or int labels, got dtype {det.dtype}")
    if tolerance_px < 0:
        raise ValueError(f"tolerance_px must be >= 0, got {tolerance_px}")
    present = np.unique(labels)
    present = present[present > 0]
    masks = [as_bool_mask(m, "truth_masks[i]", det.shape) for m in truth_masks]
    touched: set[int] = set()
    matched: list[tuple[int, ...]] = []
    for m in masks:
        found = np.unique(labels[_dilate(m, tolerance_px)])
        hits = tuple(int(x) for x in found if x > 0)
        matched.append(hits)
        touched.update(hits)
    return MatchResult(
        detected=tuple(bool(h) for h in matched),
        matched_labels=tuple(matched),
        false_labels=tuple(int(x) for x in present if int(x) not in touched),
        n_truth=len(masks),
        n_detections=int(present.size),
    )

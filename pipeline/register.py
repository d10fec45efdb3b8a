"""Registration: where a part lies relative to a taught reference, and moving taught
images and masks with it (the first step of a variation model).

A taught variation model (per-pixel mean and spread of defect-free parts' scores) only
means something where the current part lies as the taught ones did. The pose is
estimated from the part's outline as the method finds it (any bool part mask): the
lateral shift from the outline's centre of area, the in-plane rotation from the
orientation of its principal axis where the outline has one (an elongated outline;
a round part's rotation is invisible in its outline and reported as 0). Taught images
are moved by **nearest-sample** moves (:func:`move_image`): interpolating the
one-sample-wide structures of a score image (bin-crossing rings of a lens) would lower
the taught level on them and make them fire; the threshold's dilation absorbs the
half-sample a nearest move may be off.

Conventions: pixel coordinates (row, column) of sample centres; a pose maps the
reference frame to the current one, ``p_cur = R(θ) (p_ref − c_ref) + c_ref + t`` with
``c_ref`` the reference outline's centre, ``t`` the shift (rows, columns) and θ the
rotation (counter-clockwise in the (x = column, y = row) plane).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from pipeline._validate import as_bool_mask

__all__ = ["Outline", "Pose", "border_band", "describe_outline", "estimate_pose",
           "match_outline", "move_image", "move_mask", "normalised_correlation",
           "outline_perimeter", "outline_residual", "reference_coordinates",
           "refine_shift", "subsample_envelope"]

#: Below this anisotropy ((λ₁ − λ₂)/(λ₁ + λ₂) of the outline's second moments) the
#: principal axis is not defined well enough to measure a rotation: a disc's is noise.
MIN_ANISOTROPY = 0.05
#: The interpolation of sub-sample moves (:func:`move_image` with ``subsample``).
SUBSAMPLE_FLAGS = cv2.INTER_LINEAR


@dataclass(frozen=True)
class Outline:
    """Shape descriptors of a part outline (a bool mask).

    Attributes
    ----------
    centre_px : (float, float)
        (row, column) of the centre of area.
    area_px : int
    orientation_rad : float
        Angle of the principal axis against the column axis, in (−π/2, π/2].
    anisotropy : float
        (λ₁ − λ₂)/(λ₁ + λ₂) of the second central moments: 0 for a disc or a square.
    touches_border : bool
        The outline reaches the field's border: part of the part may lie outside.
    spread_px : (float, float)
        Standard deviations of the outline's samples along its principal axis and across
        it (√λ₁, √λ₂); NaN when not known (an outline stored before they were).
    """

    centre_px: tuple[float, float]
    area_px: int
    orientation_rad: float
    anisotropy: float
    touches_border: bool
    spread_px: tuple[float, float] = (math.nan, math.nan)

    @property
    def diameter_px(self) -> float:
        """Equivalent diameter 2·√(area/π)."""
        return 2.0 * math.sqrt(self.area_px / math.pi)

    def to_array(self) -> np.ndarray:
        """(8,) float64: row, column, area, orientation, anisotropy, touches_border and
        the two spreads."""
        return np.array([*self.centre_px, self.area_px, self.orientation_rad,
                         self.anisotropy, float(self.touches_border), *self.spread_px],
                        np.float64)

    @classmethod
    def from_array(cls, a: np.ndarray) -> Outline:
        """The outline of :meth:`to_array` (6 values, as stored before the spreads: NaN)."""
        v = np.asarray(a, np.float64).ravel()
        if v.shape not in ((6,), (8,)):
            raise ValueError(f"outline descriptor: expected 6 or 8 values, got shape {v.shape}")
        spread = (float(v[6]), float(v[7])) if v.size == 8 else (math.nan, math.nan)
        return cls((float(v[0]), float(v[1])), int(v[2]), float(v[3]), float(v[4]),
                   bool(v[5]), spread)


@dataclass(frozen=True)
class Pose:
    """A placement relative to a reference outline.

    Attributes
    ----------
    shift_px : (float, float)
        (rows, columns) the part's centre moved.
    rotation_rad : float
        In-plane rotation about the reference centre.
    centre_px : (float, float)
        The reference outline's centre (the rotation's centre).
    scale : (float, float)
        Size of the part against the reference along the reference's principal axis and
        across it (1: the same size), about the reference centre, before the rotation.
    axis_rad : float
        The reference's principal axis against the column axis (the scale's axes).
    tilt_deg : (float, float)
        Tilt out of the plane about the y and x axes (x, y), where the method measures
        it; (0, 0) where it cannot see tilt (an outline, a pose image).
    measured_px : (float, float) or None
        The shift as measured, where ``shift_px`` is the whole-sample move a method chose
        near it (the fusion methods move their taught weights by whole samples): what
        :meth:`to_dict` reports. None: ``shift_px`` is the measured shift.
    """

    shift_px: tuple[float, float] = (0.0, 0.0)
    rotation_rad: float = 0.0
    centre_px: tuple[float, float] = (0.0, 0.0)
    scale: tuple[float, float] = (1.0, 1.0)
    axis_rad: float = 0.0
    tilt_deg: tuple[float, float] = (0.0, 0.0)
    measured_px: tuple[float, float] | None = None

    @property
    def scaled(self) -> bool:
        return self.scale != (1.0, 1.0)

    def to_dict(self, pitch_mm: tuple[float, float]) -> dict:
        """``{"shift_mm": [x, y], "rotation_deg": r, "tilt_deg": [x, y]}`` for sample pitch
        (dx, dy) in mm; the shift to a fraction of a sample as measured (0.1 µm)."""
        dx, dy = pitch_mm
        sy, sx = self.shift_px if self.measured_px is None else self.measured_px
        return {"shift_mm": [round(sx * dx, 4), round(sy * dy, 4)],
                "rotation_deg": round(math.degrees(self.rotation_rad), 3),
                "tilt_deg": [round(float(self.tilt_deg[0]), 3), round(float(self.tilt_deg[1]), 3)]}

    def is_identity(self) -> bool:
        """True when a nearest-sample move by this pose changes nothing."""
        return (round(self.shift_px[0]) == 0 and round(self.shift_px[1]) == 0
                and self.rotation_rad == 0.0 and not self.scaled)


def describe_outline(mask) -> Outline:
    """Centre, area, principal axis and border contact of a part mask.

    Parameters
    ----------
    mask : array_like of bool, shape (H, W)

    Returns
    -------
    Outline

    Raises
    ------
    ValueError
        An empty mask (no part).
    """
    m = as_bool_mask(mask, "mask")
    ys, xs = np.nonzero(m)
    if ys.size == 0:
        raise ValueError("mask: is empty; no outline to describe")
    cy, cx = float(ys.mean()), float(xs.mean())
    dy, dx = ys - cy, xs - cx
    mu20, mu02, mu11 = float((dx * dx).mean()), float((dy * dy).mean()), float((dx * dy).mean())
    orientation = 0.5 * math.atan2(2.0 * mu11, mu20 - mu02)
    spread = mu20 + mu02
    aniso = math.hypot(mu20 - mu02, 2.0 * mu11) / spread if spread > 0 else 0.0
    border = bool(m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any())
    half = math.hypot(mu20 - mu02, 2.0 * mu11) / 2.0
    lam1, lam2 = spread / 2.0 + half, max(spread / 2.0 - half, 0.0)
    return Outline((cy, cx), int(ys.size), orientation, aniso, border,
                   (math.sqrt(lam1), math.sqrt(lam2)))


def estimate_pose(reference: Outline, part: Outline, *,
                  min_anisotropy: float = MIN_ANISOTROPY, scale: bool = False,
                  min_scale_px: float = 1.0, min_rotation_px: float = 1.0) -> Pose:
    """The pose of ``part`` relative to ``reference`` (shift of the centres, rotation of
    the principal axes where both outlines have one; else 0).

    Parameters
    ----------
    reference, part : Outline
    min_anisotropy : float, optional
        Outlines rounder than this have no measurable rotation.
    scale : bool, optional
        Also estimate the part's size against the reference along the reference's
        principal axes (the ratio of the outlines' spreads; one ratio for a round
        outline). The structure of a part's score scales with the part (the deflection of
        a cylinder or lens at x depends on x/R), so a lot whose size varies needs it.
    min_scale_px : float, optional
        A scale that moves the outline's end (√3 spreads from the centre: the end of a
        bar of that spread) by less than this many samples is left at 1: the sampled
        outline jitters by about that much, and the nearest-sample moves and the
        threshold's dilation absorb it.
    min_rotation_px : float, optional
        Likewise, a rotation that moves the outline's end by less than this many samples
        is left at 0: the orientation of a moderately elongated outline swings by a degree
        when a few samples at one corner come and go (a headlamp cover at 0.296
        anisotropy read 0.95° on a part placed without any), and drawing the excluded
        zones and the taught images turned by it moves their edges by one sample along
        half their length — a one-sample line of "defect" along every zone.

    Returns
    -------
    Pose
    """
    shift = (part.centre_px[0] - reference.centre_px[0],
             part.centre_px[1] - reference.centre_px[1])
    rotation = 0.0
    anisotropic = min(reference.anisotropy, part.anisotropy) >= min_anisotropy
    if anisotropic:
        d = part.orientation_rad - reference.orientation_rad
        # An axis has no sign: the difference is defined modulo π.
        rotation = (d + math.pi / 2) % math.pi - math.pi / 2
        reach = math.sqrt(3.0) * max(part.spread_px)  # the outline's end
        if abs(rotation) * reach < min_rotation_px:
            rotation = 0.0
    factors = (1.0, 1.0)
    ref_s, cur_s = reference.spread_px, part.spread_px
    if scale and all(math.isfinite(v) and v > 0 for v in (*ref_s, *cur_s)):
        if anisotropic:
            raw = (cur_s[0] / ref_s[0], cur_s[1] / ref_s[1])
        else:
            one = math.hypot(*cur_s) / math.hypot(*ref_s)
            raw = (one, one)
        factors = tuple(f if abs(f - 1.0) * math.sqrt(3.0) * r >= min_scale_px else 1.0
                        for f, r in zip(raw, ref_s, strict=True))  # type: ignore[assignment]
    return Pose(shift, rotation, reference.centre_px, factors,
                reference.orientation_rad if anisotropic else 0.0)


def match_outline(reference_mask, mask, pose: Pose, *, max_steps: int = 64) -> Pose:
    """Refine ``pose``'s shift to the whole-sample shift at which the reference outline,
    moved and cut by the field like the part, overlaps the part's outline best (largest
    IoU; a hill climb over the 8 neighbouring shifts from ``pose``'s rounded shift).

    For a part the field's border cuts the centre of area of what is seen is biased
    towards the field; the overlap of like with like is not.

    Parameters
    ----------
    reference_mask, mask : array_like of bool, shape (H, W)
        The reference outline and the current part's.
    pose : Pose
        The starting pose (e.g. :func:`estimate_pose`); its rotation is kept.
    max_steps : int, optional

    Returns
    -------
    Pose
    """
    ref = as_bool_mask(reference_mask, "reference_mask")
    cur = as_bool_mask(mask, "mask")
    if ref.shape != cur.shape:
        raise ValueError(f"reference_mask {ref.shape} and mask {cur.shape} differ")

    def iou(dy: int, dx: int) -> float:
        moved = move_mask(ref, replace(pose, shift_px=(float(dy), float(dx))))
        union = int((moved | cur).sum())
        return int((moved & cur).sum()) / union if union else 0.0

    best = (round(pose.shift_px[0]), round(pose.shift_px[1]))
    seen = {best: iou(*best)}
    for _ in range(max_steps):
        cands = [(best[0] + a, best[1] + b) for a in (-1, 0, 1) for b in (-1, 0, 1)]
        for c in cands:
            if c not in seen:
                seen[c] = iou(*c)
        nxt = max(cands, key=lambda c: (seen[c], -abs(c[0] - best[0]) - abs(c[1] - best[1])))
        if seen[nxt] <= seen[best]:
            break
        best = nxt
    return replace(pose, shift_px=(float(best[0]), float(best[1])))


#: Structure images are smoothed by a Gaussian of this σ (samples) before they are
#: correlated (:func:`refine_shift`): the correlation peak of one-sample-wide rings is then
#: round enough for a parabola to place it to a fraction of a sample.
REFINE_SMOOTH_PX = 1.0
#: ... and the refined shift is kept only where the correlation at its whole-sample peak
#: reaches this (the part has the reference's structure) and the peak lies inside the
#: searched window (not at its edge).
REFINE_MIN_NCC = 0.5


def refine_shift(reference_image, image, pose: Pose, mask, *, radius_px: int = 2,
                 ) -> tuple[Pose, float | None]:
    """Refine ``pose``'s shift to a fraction of a sample from the part's own structure.

    The reference image (a taught score in the reference frame) is moved by ``pose`` with
    every whole-sample shift within ``radius_px`` of its rounded shift; the normalised
    cross-correlation with ``image`` over ``mask`` (both smoothed by
    :data:`REFINE_SMOOTH_PX`) is taken at each, and a parabola through the best one and its
    neighbours along each axis gives the sub-sample peak. The outline's centre of area
    (:func:`estimate_pose`) jitters by a few tenths of a sample as the thresholded outline
    gains or loses a sample; the structure inside it does not.

    Parameters
    ----------
    reference_image : array_like of shape (H, W)
        In the reference frame.
    image : array_like of shape (H, W)
        The current part's image of the same kind.
    pose : Pose
        The starting pose (rotation and scale are kept).
    mask : array_like of bool, shape (H, W)
        Where the two are compared (the part, in the current frame).
    radius_px : int, optional

    Returns
    -------
    (Pose, float or None)
        The refined pose (``pose`` unchanged where the peak is not found: flat images, a
        correlation below :data:`REFINE_MIN_NCC`, the peak at the window's edge) and the
        correlation at the whole-sample peak (None where it could not be computed).
    """
    ref = np.asarray(reference_image, np.float32)
    img = np.asarray(image, np.float32)
    m = as_bool_mask(mask, "mask")
    if ref.shape != img.shape or m.shape != img.shape:
        raise ValueError(f"reference_image {ref.shape}, image {img.shape} and mask {m.shape} "
                         "must have one shape")
    if radius_px < 1:
        raise ValueError(f"radius_px must be >= 1, got {radius_px}")
    if int(m.sum()) < 16:
        return pose, None
    k = (0, 0)
    smooth_ref = cv2.GaussianBlur(ref, k, REFINE_SMOOTH_PX)
    b = cv2.GaussianBlur(img, k, REFINE_SMOOTH_PX)[m].astype(np.float64)
    r0, c0 = round(pose.shift_px[0]), round(pose.shift_px[1])
    n = 2 * radius_px + 1
    ncc = np.full((n, n), -np.inf)
    for i in range(n):
        for j in range(n):
            moved = move_image(smooth_ref, replace(
                pose, shift_px=(float(r0 + i - radius_px), float(c0 + j - radius_px))))
            v = normalised_correlation(moved[m].astype(np.float64), b)
            if v is not None:
                ncc[i, j] = v
    pi, pj = np.unravel_index(int(np.argmax(ncc)), ncc.shape)
    i, j = int(pi), int(pj)
    best = float(ncc[i, j])
    if not np.isfinite(best):
        return pose, None
    if best < REFINE_MIN_NCC or i in (0, n - 1) or j in (0, n - 1):
        return pose, best

    def vertex(lo: float, mid: float, hi: float) -> float:
        den = lo - 2.0 * mid + hi
        if not (np.isfinite(lo) and np.isfinite(hi)) or den >= 0:
            return 0.0
        return float(np.clip(0.5 * (lo - hi) / den, -0.5, 0.5))

    fy = vertex(ncc[i - 1, j], best, ncc[i + 1, j])
    fx = vertex(ncc[i, j - 1], best, ncc[i, j + 1])
    shift = (r0 + i - radius_px + fy, c0 + j - radius_px + fx)
    return replace(pose, shift_px=(float(shift[0]), float(shift[1]))), best


def border_band(shape: tuple[int, int], width_px: int) -> np.ndarray:
    """The samples within ``width_px`` of the field's border; bool (H, W)."""
    h, w = shape
    band = np.zeros((h, w), bool)
    if width_px > 0:
        band[:width_px] = band[-width_px:] = True
        band[:, :width_px] = band[:, -width_px:] = True
    return band


def _inverse_map(pose: Pose) -> np.ndarray:
    """2×3 affine matrix (x = column, y = row) from current to reference coordinates."""
    c, s = math.cos(pose.rotation_rad), math.sin(pose.rotation_rad)
    cy, cx = pose.centre_px
    ty, tx = pose.shift_px
    # p_ref = S⁻¹ R(−θ)(p_cur − c − t) + c, S the scale along the reference's axes
    lin = np.array([[c, s], [-s, c]], np.float64)
    if pose.scaled:
        ca, sa = math.cos(pose.axis_rad), math.sin(pose.axis_rad)
        axes = np.array([[ca, -sa], [sa, ca]], np.float64)
        lin = axes @ np.diag([1.0 / pose.scale[0], 1.0 / pose.scale[1]]) @ axes.T @ lin
    ox, oy = cx + tx, cy + ty
    off = np.array([cx, cy]) - lin @ np.array([ox, oy])
    return np.hstack([lin, off[:, None]])


def move_image(image, pose: Pose, *, to_reference: bool = False,
               subsample: bool = False) -> np.ndarray:
    """Move a taught image by ``pose``: nearest-sample moves, or to a fraction of a sample.

    Parameters
    ----------
    image : array_like of shape (H, W), real
        An image in the reference frame (``to_reference=False``: it is moved to where the
        current part lies), or in the current frame (``to_reference=True``: moved back
        into the reference frame, e.g. a teach part's score before it is accumulated).
    pose : Pose
    to_reference : bool, optional
    subsample : bool, optional
        Move by the pose's exact (fractional) shift with bilinear interpolation
        (:data:`SUBSAMPLE_FLAGS`) instead of the nearest sample: what registers the teach
        lot's scores onto each other and the taught mean onto the part (see
        :func:`subsample_envelope` for the spread that must not be interpolated).

    Returns
    -------
    ndarray of shape (H, W), float32
        Samples that would come from outside the field take the nearest edge sample.
    """
    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 2:
        raise ValueError(f"image: expected (H, W), got shape {img.shape}")
    if not subsample and pose.rotation_rad == 0.0 and not pose.scaled:
        return _shift(img, round(pose.shift_px[0]), round(pose.shift_px[1]), to_reference,
                      fill=None)
    if subsample and pose.rotation_rad == 0.0 and not pose.scaled \
            and pose.shift_px == (0.0, 0.0):
        return img.copy()
    m = _inverse_map(pose)  # current → reference: a move to the current part samples it
    if to_reference:
        m = cv2.invertAffineTransform(m)  # reference → current
    h, w = img.shape
    flags = SUBSAMPLE_FLAGS if subsample else cv2.INTER_NEAREST
    return cv2.warpAffine(img, m, (w, h), flags=flags | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


def subsample_envelope(image, pose: Pose) -> np.ndarray:
    """The maximum of a taught image over the sub-sample neighbourhood of ``pose``: the
    image moved by the nearest-sample move and by the moves to the four whole samples
    round the pose's exact place (floor and ceiling of each shift), taken sample by sample.

    A spread (σ) or envelope interpolated between samples is lowered on a
    one-sample-wide ring (the bin-crossing rings of a lens' score); the maximum over the
    samples that bracket the exact place keeps it, while the mean moves by interpolation.

    Parameters
    ----------
    image : array_like of shape (H, W), real
        In the reference frame.
    pose : Pose

    Returns
    -------
    ndarray of shape (H, W), float32
    """
    ty, tx = pose.shift_px
    out = move_image(image, pose)
    for dy in {math.floor(ty), math.ceil(ty)}:
        for dx in {math.floor(tx), math.ceil(tx)}:
            np.maximum(out, move_image(image, replace(pose, shift_px=(float(dy), float(dx)))),
                       out=out)
    return out


def move_mask(mask, pose: Pose) -> np.ndarray:
    """Move a bool mask taught in the reference frame to the current part (nearest-sample);
    nothing comes in from outside the field.

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    m = as_bool_mask(mask, "mask")
    if pose.rotation_rad == 0.0 and not pose.scaled:
        return _shift(m, round(pose.shift_px[0]), round(pose.shift_px[1]), False, fill=False)
    h, w = m.shape
    out = cv2.warpAffine(m.astype(np.uint8), _inverse_map(pose), (w, h),
                         flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out.astype(bool)


def _shift(a: np.ndarray, dy: int, dx: int, to_reference: bool, fill) -> np.ndarray:
    """Integer shift by (dy, dx) (or back by it); edge-replicate (``fill=None``) or fill."""
    if to_reference:
        dy, dx = -dy, -dx
    h, w = a.shape
    rows = np.clip(np.arange(h) - dy, 0, h - 1)
    cols = np.clip(np.arange(w) - dx, 0, w - 1)
    out = a[np.ix_(rows, cols)]
    if fill is not None:
        out = out.copy()
        if dy > 0:
            out[:min(dy, h)] = fill
        elif dy < 0:
            out[max(h + dy, 0):] = fill
        if dx > 0:
            out[:, :min(dx, w)] = fill
        elif dx < 0:
            out[:, max(w + dx, 0):] = fill
    return out


def reference_coordinates(x_mm: np.ndarray, y_mm: np.ndarray, pose: Pose,
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Where each current sample (H, W grid of ``x_mm`` × ``y_mm``) lay in the reference
    frame, in mm: regions drawn for the reference part (design features) are evaluated
    there, so they move with the part exactly.

    Parameters
    ----------
    x_mm : ndarray of shape (W,), y_mm : ndarray of shape (H,)
        Uniform sample centres.
    pose : Pose

    Returns
    -------
    (xx, yy) : two ndarrays of shape (H, W)
    """
    x = np.asarray(x_mm, np.float64)
    y = np.asarray(y_mm, np.float64)
    cols, rows = np.meshgrid(np.arange(x.size, dtype=np.float64),
                             np.arange(y.size, dtype=np.float64))
    m = _inverse_map(pose)
    rc = m[0, 0] * cols + m[0, 1] * rows + m[0, 2]
    rr = m[1, 0] * cols + m[1, 1] * rows + m[1, 2]
    dx = float(np.mean(np.diff(x))) if x.size > 1 else 1.0
    dy = float(np.mean(np.diff(y))) if y.size > 1 else 1.0
    return x[0] + rc * dx, y[0] + rr * dy


def normalised_correlation(a: np.ndarray, b: np.ndarray) -> float | None:
    """Normalised cross-correlation of two images of one shape, at zero shift.

    Computed in the arrays' own dtype (give float64 for a sum over many samples).

    Parameters
    ----------
    a, b : ndarray, same shape (any)

    Returns
    -------
    float in [-1, 1], or None where either is flat (no variance to correlate).

    >>> x = np.arange(12.0).reshape(3, 4)
    >>> normalised_correlation(x, 2 * x + 1), normalised_correlation(x, -x)
    (1.0, -1.0)
    """
    a = a - a.mean()
    b = b - b.mean()
    den = math.sqrt(float((a * a).sum()) * float((b * b).sum()))
    return float((a * b).sum()) / den if den > 0 else None


def outline_perimeter(mask) -> float:
    """Length of a part mask's outer outline in samples (its contours' polygon length).

    The area a band of width ``w`` samples all round the outline adds or removes is
    ≈ ``perimeter · w``: for a disc of diameter d, π·d; for an elongated part more than
    for a disc of the same area.

    Parameters
    ----------
    mask : array_like of bool, shape (H, W)

    Returns
    -------
    float
        0 for an empty mask.

    >>> m = np.zeros((40, 40), bool); m[10:30, 5:35] = True
    >>> round(outline_perimeter(m))
    96
    """
    m = as_bool_mask(mask, "mask").astype(np.uint8)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    return float(sum(cv2.arcLength(c, True) for c in contours))


def outline_residual(reference_mask, part_mask, pose: Pose, *, ignore=None) -> float:
    """1 − IoU of the reference outline moved by ``pose`` and the part's outline: 0 for
    the same shape in the same place, 1 for no overlap.

    Parameters
    ----------
    reference_mask, part_mask : array_like of bool, shape (H, W)
    pose : Pose
    ignore : array_like of bool, shape (H, W), optional
        Samples left out of both (e.g. a band along the field's border, where the data
        cannot tell the part's outline).

    Returns
    -------
    float
    """
    ref = move_mask(reference_mask, pose)
    cur = as_bool_mask(part_mask, "part_mask")
    if ref.shape != cur.shape:
        raise ValueError(f"reference_mask {ref.shape} and part_mask {cur.shape} differ")
    if ignore is not None:
        keep = ~as_bool_mask(ignore, "ignore")
        ref, cur = ref & keep, cur & keep
    union = int((ref | cur).sum())
    return 1.0 - int((ref & cur).sum()) / union if union else 0.0

"""Inverse light-field illumination: teach with a coded series, inspect one image (thesis ch. 7).

Teach (7.2.2.1): with a defect-free reference part between the light-field
generator and the telecentric camera, the coded series of Alg. 3.1 decodes for
every camera pixel the display pixel whose light the part turns parallel to the
axis. Exactly those display pixels form the inverse light field ``L̃'``
(:func:`inverse_light_field`). Showing it on the reference once more gives the
expected image; the camera pixels that are clearly lit in it form the
inspectable mask (:func:`inspectable_mask`) — steep flanks the generator cannot
serve (7.2.2.2, 7.2.2.3) are left out rather than reported as defects.

Inspect: one image under ``L̃'``. Absorbers block the light, bubbles and shape
defects turn it away from the axis, so defects are *dark* pixels inside the
mask (:func:`inspect_inverse_lf`). The method is very sensitive to the part's
pose and type (7.2.2: a 2 mm shift, a 2° tilt, a thicker vial make most of the
part dark); the global check reports that as its own reason instead of a flood
of defects.

:func:`darkness_score` (relative loss of light against an expected image) is
shared with the bright-field baselines, whose expectation is a local
background (:func:`local_background`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from pipeline._validate import as_code_maps, as_float32_like
from pipeline.multiplex import code_bit_count

__all__ = [
    "InverseLfResult",
    "darkness_score",
    "display_px_per_mm",
    "estimate_part_shift",
    "inspect_inverse_lf",
    "inspectable_mask",
    "inverse_light_field",
    "lens_move",
    "local_background",
    "move_field",
    "teach_image_count",
]

REASON_MISALIGNED = "misaligned or wrong part type"
#: Below this normalised cross-correlation of the pose image with the taught one the part
#: does not match the taught part (good parts correlate near 1, unrelated images near 0).
MIN_POSE_MATCH = 0.5
#: Pose-image shifts whose correlation lies this close to the best are alike: where they
#: spread beyond the best one's neighbours (a ridge: a part that looks the same along a
#: direction), the smallest of them is the pose (:func:`estimate_part_shift`).
AMBIGUOUS_NCC = 0.01


def teach_image_count(display_shape: tuple[int, int]) -> int:
    """Images of the inverse light-field teach: ``2(⌈log2 U⌉ + ⌈log2 V⌉) + 3``.

    Every bit is shown as pattern and complement; the ``+ 3`` are the dark frame,
    the verification image under the taught light field and the pose image (every
    display pixel on, :func:`estimate_part_shift`).

    Parameters
    ----------
    display_shape : (V, U)

    Returns
    -------
    int
    """
    n_v, n_u = display_shape
    return 2 * (code_bit_count(int(n_u)) + code_bit_count(int(n_v))) + 3


def inverse_light_field(
    u: np.ndarray, v: np.ndarray, valid: np.ndarray, *, display_shape: tuple[int, int]
) -> np.ndarray:
    """Display pixels that the reference part turns parallel to the camera axis.

    Parameters
    ----------
    u, v : ndarray of int, shape (H, W)
        Display column and row decoded per camera pixel with the reference part in place.
    valid : ndarray of bool, shape (H, W)
    display_shape : (V, U)

    Returns
    -------
    ndarray of bool, shape (V, U)
        The inverse light field ``L̃'`` as a display mask.
    """
    u, v, valid = as_code_maps(u, v, valid)
    n_v, n_u = (int(display_shape[0]), int(display_shape[1]))
    if n_v < 1 or n_u < 1:
        raise ValueError(f"display_shape must be positive, got {display_shape}")
    ok = valid & (u >= 0) & (u < n_u) & (v >= 0) & (v < n_v)
    mask = np.zeros((n_v, n_u), dtype=bool)
    mask[v[ok], u[ok]] = True
    return mask


def inspectable_mask(
    reference: np.ndarray,
    *,
    dark: np.ndarray | float = 0.0,
    noise_sigma: float | np.ndarray,
    valid: np.ndarray | None = None,
    k: float = 10.0,
    min_size: int = 4,
) -> np.ndarray:
    """Camera pixels that the taught light field lights clearly on the reference part.

    Parameters
    ----------
    reference : ndarray, shape (H, W)
        Image of the reference part under the inverse light field.
    dark : ndarray of shape (H, W) or float
        Dark frame (generator off).
    noise_sigma : float or ndarray of shape (H, W)
        Frame noise.
    valid : ndarray of bool, shape (H, W), optional
        Decoded pixels of the teach; the mask is restricted to them.
    k : float
        A pixel is inspectable when ``reference - dark >= k · noise_sigma``; with
        ``k = 10`` a pixel that loses half its light is 5 σ below its expectation.
    min_size : int
        Connected groups smaller than this are dropped (isolated lucky pixels
        cannot be inspected reliably).

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    ref = _as_image(reference, "reference")
    signal = ref - as_float32_like(dark, ref.shape, "dark")
    sigma = as_float32_like(noise_sigma, ref.shape, "noise_sigma")
    mask = signal >= k * sigma
    mask &= signal > 0
    if valid is not None:
        valid = np.asarray(valid, dtype=bool)
        if valid.shape != ref.shape:
            raise ValueError(f"valid must have shape {ref.shape}, got {valid.shape}")
        mask &= valid
    if min_size > 1 and mask.any():
        labels, n = ndimage.label(mask)
        sizes = np.bincount(labels.ravel(), minlength=n + 1)
        keep = sizes >= min_size
        keep[0] = False
        mask = keep[labels]
    return mask


def darkness_score(
    image: np.ndarray,
    expected: np.ndarray,
    mask: np.ndarray,
    *,
    dark: np.ndarray | float = 0.0,
) -> np.ndarray:
    """Relative loss of light ``clip(1 - (image - dark)/(expected - dark), 0, 1)`` inside ``mask``.

    Parameters
    ----------
    image, expected : ndarray, shape (H, W)
    mask : ndarray of bool, shape (H, W)
        Where the expectation is meaningful; the score is 0 elsewhere.
    dark : ndarray of shape (H, W) or float

    Returns
    -------
    ndarray of float32, shape (H, W)
        0 = as bright as expected, 1 = completely dark.
    """
    img = _as_image(image, "image")
    exp = _as_image(expected, "expected")
    if exp.shape != img.shape:
        raise ValueError(f"expected must have shape {img.shape}, got {exp.shape}")
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != img.shape:
        raise ValueError(f"mask must have shape {img.shape}, got {mask.shape}")
    d = as_float32_like(dark, img.shape, "dark")
    den = exp - d
    ok = mask & (den > 0)
    score = np.zeros(img.shape, dtype=np.float32)
    score[ok] = np.clip(1.0 - (img[ok] - d[ok]) / den[ok], 0.0, 1.0)
    return score


def local_background(image: np.ndarray, *, size: int = 15) -> np.ndarray:
    """Expected bright-field level: a median over a window larger than the defects.

    Parameters
    ----------
    image : ndarray, shape (H, W)
    size : int
        Odd window side in pixels; defects smaller than about ``size/2`` do not
        pull the median down.

    Returns
    -------
    ndarray of float32, shape (H, W)
    """
    img = _as_image(image, "image")
    if size < 3 or size % 2 == 0:
        raise ValueError(f"size must be an odd integer >= 3, got {size}")
    return ndimage.median_filter(img, size=size, mode="nearest").astype(np.float32)


@dataclass(frozen=True, eq=False)
class InverseLfResult:
    """Outcome of one inverse light-field inspection.

    Attributes
    ----------
    score : ndarray of float32, shape (H, W)
        :func:`darkness_score` against the taught reference image, 0 outside the mask.
    defects : ndarray of bool, shape (H, W)
        ``score >= dark_fraction`` inside the mask.
    dark_area_fraction : float
        Fraction of the inspectable mask that is dark in groups (a dark pixel with at
        least half of its inspectable 3×3 neighbours dark).
    reason : str or None
        ``"misaligned or wrong part type: …"`` when the global check fails.
    """

    score: np.ndarray
    defects: np.ndarray
    dark_area_fraction: float
    reason: str | None


def inspect_inverse_lf(
    image: np.ndarray,
    reference: np.ndarray,
    mask: np.ndarray,
    *,
    dark: np.ndarray | float = 0.0,
    dark_fraction: float = 0.5,
    global_limit: float = 0.15,
) -> InverseLfResult:
    """Inspect one image under the taught inverse light field.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        The inspection image.
    reference : ndarray, shape (H, W)
        The reference part's image under the same light field (taught).
    mask : ndarray of bool, shape (H, W)
        Inspectable pixels (:func:`inspectable_mask`).
    dark : ndarray of shape (H, W) or float
    dark_fraction : float
        A pixel is dark when it lost at least this fraction of its expected light.
    global_limit : float
        When more than this fraction of the inspectable area is dark, the part as a
        whole does not match the taught one (shifted, tilted, wrong type, wrong
        index): the result carries that reason. On the simulated biconvex lens a
        bubble, an absorber or a 1.5 mm shape cut darken 0.2-1.3 % of the
        inspectable area, while a 2 mm lateral shift darkens 54 %, IOR +10 % 31 %
        and a vial with a 1.3 mm instead of 1.0 mm wall 22 % (7.2.2).

    Returns
    -------
    InverseLfResult
    """
    if not 0 < dark_fraction <= 1:
        raise ValueError(f"dark_fraction must lie in (0, 1], got {dark_fraction}")
    if not 0 < global_limit < 1:
        raise ValueError(f"global_limit must lie in (0, 1), got {global_limit}")
    score = darkness_score(image, reference, mask, dark=dark)
    mask = np.asarray(mask, dtype=bool)
    defects = mask & (score >= dark_fraction)
    area = int(mask.sum())
    # A part that does not match darkens areas; a registered part whose light field sits
    # up to half a lens pitch off its ideal place darkens single pixels scattered over the
    # lens apertures. Count a dark pixel towards the global check only where at least half
    # of the inspectable pixels of its 3×3 neighbourhood are dark too.
    near_dark = ndimage.uniform_filter(defects.astype(np.float32), 3, mode="constant")
    near_mask = ndimage.uniform_filter(mask.astype(np.float32), 3, mode="constant")
    coherent = defects & (near_dark >= 0.5 * near_mask)
    fraction = float(coherent.sum() / area) if area else 1.0
    reason = None
    if area == 0:
        reason = f"{REASON_MISALIGNED}: the taught light field has no inspectable pixels"
    elif fraction > global_limit:
        reason = (
            f"{REASON_MISALIGNED}: {100 * fraction:.0f} % of the inspectable area is dark "
            f"(limit {100 * global_limit:.0f} %); check the part's position, tilt and type"
        )
    return InverseLfResult(score, defects, fraction, reason)


def display_px_per_mm(
    u: np.ndarray, v: np.ndarray, valid: np.ndarray, x_mm: np.ndarray, y_mm: np.ndarray,
    *, lens_pitch_px: float, min_inliers: float = 0.5,
) -> np.ndarray | None:
    """Display pixels per object millimetre, from the teach's decoded maps.

    Where a camera pixel sees the generator through air (or a flat window) it decodes the
    central pixel of the microlens it looks through, so the decoded display coordinate
    follows the camera's world coordinate along the lens lattice. The affine fit of
    :func:`pipeline.lfg_calibration.fit_world_to_display`, refitted twice without the
    pixels off it by more than one lens pitch (those that see through the part, whose
    decoded pixels follow the part's deflection instead), gives that map.

    Parameters
    ----------
    u, v : ndarray of int, shape (H, W)
    valid : ndarray of bool, shape (H, W)
    x_mm : ndarray, shape (W,)
    y_mm : ndarray, shape (H,)
    lens_pitch_px : float
        Microlens pitch in display pixels (the generator's INFO).
    min_inliers : float
        The share of decoded pixels the fit must explain within one lens pitch.

    Returns
    -------
    ndarray of float64, shape (2, 2), or None
        ``[[du/dx, du/dy], [dv/dx, dv/dy]]``; None where too few pixels follow one affine
        map (a part that fills the field: take the map from the LFG calibration instead).
    """
    from pipeline.lfg_calibration import fit_world_to_display

    u, v, valid = as_code_maps(u, v, valid)
    if int(valid.sum()) < 16:
        return None
    a = fit_world_to_display(u, v, valid, x_mm, y_mm, outlier_px=float(lens_pitch_px))
    rows, cols = np.nonzero(valid)
    xy = np.column_stack([np.asarray(x_mm)[cols], np.asarray(y_mm)[rows], np.ones(rows.size)])
    uv = np.column_stack([u[rows, cols], v[rows, cols]]).astype(np.float64)
    for _ in range(2):
        good = np.linalg.norm(xy @ a.T - uv, axis=1) <= float(lens_pitch_px)
        if good.sum() < 3:
            return None
        coef, *_ = np.linalg.lstsq(xy[good], uv[good], rcond=None)
        a = coef.T
    good = np.linalg.norm(xy @ a.T - uv, axis=1) <= float(lens_pitch_px)
    if good.mean() < min_inliers or abs(np.linalg.det(a[:, :2])) < 1e-9:
        return None
    return np.ascontiguousarray(a[:, :2])


def lens_move(
    shift_mm: tuple[float, float], px_per_mm: np.ndarray, lens_pitch_px: float
) -> tuple[tuple[float, float], tuple[float, float]]:
    """The display move that brings the taught light field to a part shifted by ``shift_mm``.

    The taught field holds, per camera pixel, the ray the reference part turns parallel to
    the axis. A part moved by ``s`` in the object plane needs the same rays moved by
    ``s``: the same display pixel behind the microlens ``s`` away (same direction, moved
    origin). Only whole-lens moves keep every direction, so the move is the whole number
    of lens pitches nearest ``s`` along the display axes; the part sees the rays off by
    the rest (at most half a pitch, an angle error of that over the part's local focal
    length).

    Parameters
    ----------
    shift_mm : (x, y)
        The part's shift in the object plane.
    px_per_mm : ndarray, shape (2, 2)
        :func:`display_px_per_mm` (or the LFG calibration's ``world_to_display[:, :2]``).
    lens_pitch_px : float

    Returns
    -------
    ((d_row, d_col), (x_mm, y_mm))
        The display move in display pixels (rows = v, columns = u; a whole number of
        lens pitches, generally not of pixels: :func:`move_field`), and the object-plane
        shift it realises.
    """
    a = np.asarray(px_per_mm, np.float64).reshape(2, 2)
    d_uv = a @ np.asarray(shift_mm, np.float64)
    move = np.round(d_uv / float(lens_pitch_px)) * float(lens_pitch_px)
    realised = np.linalg.solve(a, move)
    return (float(move[1]), float(move[0])), (float(realised[0]), float(realised[1]))


def move_field(field: np.ndarray, shift_px: tuple[float, float], *,
               split: float = 0.25, spread_px: tuple[int, int] = (0, 0)) -> np.ndarray:
    """The display mask ``field`` moved by ``shift_px`` (rows, columns) display pixels;
    nothing comes in from outside the display.

    A pixel's direction behind its microlens is quantised to whole display pixels, so a
    move by a fraction of a pixel is off in direction by that fraction of a pixel's angle.
    Along an axis whose fraction lies within ``split`` of one half, the field is lit at
    both neighbouring whole-pixel moves (each taught pixel becomes two), so the direction
    the part needs is among those lit; otherwise the nearest whole-pixel move is taken.

    Parameters
    ----------
    field : ndarray of bool, shape (V, U)
    shift_px : (float, float)
    split : float
        0 always takes the nearest whole-pixel move.
    spread_px : (int, int)
        Also light the field this many pixels further on either side along (rows,
        columns): directions that many pixel angles off the taught ones, for a part that
        the whole-lens move leaves off its rays by a fraction of a pitch (its local
        focusing turns that offset into a direction error).

    Returns
    -------
    ndarray of bool, shape (V, U)
    """
    f = np.asarray(field, dtype=bool)
    if f.ndim != 2:
        raise ValueError(f"field must be a display mask (V, U), got shape {f.shape}")

    def whole(v: float) -> set[int]:
        lo = math.floor(v)
        frac = v - lo
        if abs(frac - 0.5) < split:
            return {lo, lo + 1}
        return {round(v)}

    def spread(c: set[int], n: int) -> set[int]:
        return set(range(min(c) - int(n), max(c) + int(n) + 1))

    out = np.zeros_like(f)
    h, w = f.shape
    for dy in spread(whole(float(shift_px[0])), spread_px[0]):
        for dx in spread(whole(float(shift_px[1])), spread_px[1]):
            if abs(dy) >= h or abs(dx) >= w:
                continue
            out[max(dy, 0):h + min(dy, 0), max(dx, 0):w + min(dx, 0)] |= \
                f[max(-dy, 0):h + min(-dy, 0), max(-dx, 0):w + min(-dx, 0)]
    return out


def estimate_part_shift(
    reference: np.ndarray, image: np.ndarray, *, dark: np.ndarray | float = 0.0,
    min_overlap: float = 0.5,
) -> tuple[float, float, float]:
    """Where the part lies relative to the taught one, from its *pose image*.

    The pose image is taken with every display pixel on: the generator is then an
    extended source of every direction it can serve, so the image shows the part as it is
    (air and the part's servable zones lit, steep flanks and walls dark) and moves with
    it, unlike the image under the taught inverse light field, which goes dark wherever
    the part is off (a lens shifted by more than the clear band around it leaves no trace
    of how far).

    The shift is the maximum of the normalised cross-correlation of the dark-subtracted
    images over every shift that keeps at least ``min_overlap`` of the field in common
    (computed for all shifts at once by FFT, each overlap normalised on its own), with a
    parabola through the neighbours for the sub-pixel part. Phase correlation was tried
    first and is biased towards zero by the large uniformly lit areas of such images (a
    vial's 2 mm shift read as 1.2 mm).

    Parameters
    ----------
    reference, image : ndarray, shape (H, W)
        The taught part's pose image and the current part's.
    dark : ndarray of shape (H, W) or float
    min_overlap : float
        Shifts leaving less of the field in common are not considered.

    Returns
    -------
    (d_row, d_col, match) : (float, float, float)
        The part's shift in camera pixels (positive: down / right) and the normalised
        cross-correlation at the best whole-pixel shift (near 1 for the taught part in the
        field, near 0 for something else).
    """
    from scipy.signal import fftconvolve

    ref = _as_image(reference, "reference")
    img = _as_image(image, "image")
    if img.shape != ref.shape:
        raise ValueError(f"image must have shape {ref.shape}, got {img.shape}")
    if not 0 < min_overlap <= 1:
        raise ValueError(f"min_overlap must lie in (0, 1], got {min_overlap}")
    d = as_float32_like(dark, ref.shape, "dark").astype(np.float64)
    a = ref.astype(np.float64) - d
    b = img.astype(np.float64) - d
    a -= a.mean()
    b -= b.mean()
    ones = np.ones_like(a)

    def corr(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        # out[lag] = Σ_n x[n + lag] · y[n], lags −(H−1) … H−1 along each axis
        return fftconvolve(x, y[::-1, ::-1], mode="full")

    n = np.rint(corr(ones, ones))
    s_ab = corr(b, a)
    s_a, s_b = corr(ones, a), corr(b, ones)
    s_aa, s_bb = corr(ones, a * a), corr(b * b, ones)
    with np.errstate(invalid="ignore", divide="ignore"):
        cov = s_ab - s_a * s_b / n
        var = (s_aa - s_a * s_a / n) * (s_bb - s_b * s_b / n)
        ncc = np.where((n >= min_overlap * a.size) & (var > 0),
                       cov / np.sqrt(np.maximum(var, 1e-300)), -np.inf)
    best = float(ncc.max())
    if not np.isfinite(best):
        return 0.0, 0.0, 0.0
    # A part that looks the same along a direction (a vial along its axis) correlates
    # about as well at every shift along it: of the shifts within ``AMBIGUOUS_NCC`` of the
    # best, the smallest is taken.
    h, w = ncc.shape
    lag_r = np.arange(h)[:, None] - (a.shape[0] - 1)
    lag_c = np.arange(w)[None, :] - (a.shape[1] - 1)
    near = ncc >= best - AMBIGUOUS_NCC
    rows, cols = np.nonzero(near)
    span_r, span_c = int(np.ptp(rows)), int(np.ptp(cols))
    if span_r <= 2 * span_c + 2 and span_c <= 2 * span_r + 2:
        # a round peak (the near-best shifts spread alike along both axes, not a ridge):
        # the best, to a fraction of a pixel below — the smallest of them would bias the
        # pose towards zero (a 2 mm shift read as 1.5 mm)
        i, j = np.unravel_index(int(np.argmax(ncc)), ncc.shape)
    else:
        dist = np.where(near, lag_r * lag_r + lag_c * lag_c, np.iinfo(np.int64).max)
        i, j = np.unravel_index(int(np.argmin(dist)), ncc.shape)
    best = float(ncc[i, j])

    def vertex(lo: float, mid: float, hi: float) -> float:
        den = lo - 2 * mid + hi
        if not (np.isfinite(lo) and np.isfinite(hi)) or den > -AMBIGUOUS_NCC / 10:
            return 0.0  # no peak along this axis (flat or not a maximum)
        return float(np.clip(0.5 * (lo - hi) / den, -0.5, 0.5))

    fy = vertex(ncc[i - 1, j], best, ncc[i + 1, j]) if 0 < i < h - 1 else 0.0
    fx = vertex(ncc[i, j - 1], best, ncc[i, j + 1]) if 0 < j < w - 1 else 0.0
    return (i - (a.shape[0] - 1) + fy, j - (a.shape[1] - 1) + fx, best)


def _as_image(a: np.ndarray, name: str) -> np.ndarray:
    img = np.asarray(a, dtype=np.float32)
    if img.ndim != 2:
        raise ValueError(f"{name} must be an image of shape (H, W), got {img.shape}")
    if not np.all(np.isfinite(img)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return img

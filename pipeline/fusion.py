"""Image fusion of C dark-field channels (thesis Sec. 6.3, Eq. 6.27-6.39).

A part is imaged once per dark-field source, giving a C-channel image
``g`` of shape (C, M, N). Each channel is blind where its source is reflected
into the camera by the part's surfaces and design features (the *noise
component*); defects scatter light into the camera in some channels (the
*signal component*). Two fusions suppress the reflections:

* noise-based selective fusion (Eq. 6.33-6.34): learn the mean noise
  component mu_hat from good parts (Eq. 6.32), mark per channel the pixels
  free of reflections (``v = mu_hat < t``) and average only those channels;
* SNR-weighted fusion (Eq. 6.35-6.39): from a *signal sample* with
  artificial defects at known support positions, estimate per channel the
  signal power over the noise power at each support, interpolate between the
  supports, and weight the reflection-free channels by that SNR.

Design: every quantity that depends only on the taught data is folded into
one normalised weight image ``w`` of shape (C, M, N) with sum_c w = 1
wherever some channel can be used (0 elsewhere). Inspecting a part is then a
single weighted sum (``fuse``), a numba kernel reading the channel-first
image row by row; the weights are float32, the image may stay uint16 as it
came from the camera. Weight images are plain arrays, so registration to a
moved part can shift them (``shift_channels``) like any taught image.

Layout: channel-first ``(C, M, N)`` everywhere, a series of parts
``(P, C, M, N)``; support positions are ``(row, col)`` pixel coordinates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage
from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator

from pipeline import _fusion_kernels as _k
from pipeline._validate import as_real_array
from pipeline.register import normalised_correlation
from pipeline.robust import mad_sigma

__all__ = [
    "NoiseEstimate",
    "estimate_shift",
    "fuse",
    "fuse_noise_selective",
    "fuse_snr_weighted",
    "interpolate_supports",
    "learn_noise",
    "noise_indicator",
    "pack_weights",
    "selective_weights",
    "shift_channels",
    "snr_at_supports",
    "snr_weights",
]

#: Largest channel count accepted (a series is acquired one source at a time).
MAX_CHANNELS = 256


def _channels(x, name: str) -> np.ndarray:
    arr = as_real_array(x, name, 3, min_shape=(1, 1, 1))
    if arr.shape[0] > MAX_CHANNELS:
        raise ValueError(f"{name}: {arr.shape[0]} channels, at most {MAX_CHANNELS} supported")
    return arr


def _same_shape(a: np.ndarray, b: np.ndarray, na: str, nb: str) -> None:
    if a.shape != b.shape:
        raise ValueError(
            f"{na} and {nb} must have one shape (C, M, N), got {a.shape} and {b.shape}"
        )


@dataclass(frozen=True)
class NoiseEstimate:
    """The learned noise component of Eq. 6.32.

    Attributes
    ----------
    mean : ndarray of shape (C, M, N), float32
        mu_hat: per channel and pixel, the mean over the good parts that were
        not rejected as outliers there.
    kept : ndarray of shape (C, M, N), int16
        How many of the good parts contributed at each channel and pixel.
    sigma_floor : ndarray of shape (C,), float32
        Per channel, the robust spread between good parts (1.4826 x median
        absolute deviation from the per-pixel median over all pixels) used as
        the lower bound of the rejection width.
    """

    mean: np.ndarray
    kept: np.ndarray
    sigma_floor: np.ndarray

    @property
    def rejected_fraction(self) -> float:
        """Share of (part, channel, pixel) samples rejected as outliers."""
        n_parts = int(self.kept.max(initial=0))
        if n_parts == 0:
            return 0.0
        return float(1.0 - self.kept.mean() / n_parts)


def learn_noise(good, *, k: float = 4.0) -> NoiseEstimate:
    """Mean noise component mu_hat from N good parts, with outlier rejection (Eq. 6.32).

    Good parts are rarely all defect-free (the thesis: dust alone lights up a
    dark field), so a sample is left out of the mean where it departs from
    the per-pixel median of the N parts by more than ``k`` robust sigmas. The
    sigma is the largest of the local spread (1.4826 x MAD over the parts,
    median-filtered over 5 x 5 pixels) and two per-channel floors from the
    differences between pairs of parts pooled over all pixels: an absolute
    one (sensor noise) and a relative one over the bright reflection pixels
    times the pixel's level (a reflection's part-to-part variation scales
    with it). The floors keep a pixel where the parts happen to agree closely
    from rejecting ordinary variation. A defect in one part of three or more
    is rejected; with N = 2 the median is the mean and nothing is voted out.

    Parameters
    ----------
    good : array_like of shape (N, C, M, K)
        C-channel images of N good parts (any real dtype, finite), registered
        to one another.
    k : float, keyword-only
        Rejection width in robust sigmas, > 0.

    Returns
    -------
    NoiseEstimate
        ``mean`` (C, M, K) float32 is mu_hat; see the class for the rest.

    Raises
    ------
    ValueError
        Wrong number of dimensions, no parts, NaN/inf, ``k`` not positive.

    Examples
    --------
    >>> import numpy as np
    >>> good = np.full((3, 1, 4, 4), 10.0, np.float32); good[1, 0, 2, 2] = 500.0  # dust on part 1
    >>> float(learn_noise(good).mean[0, 2, 2])
    10.0
    """
    stack = as_real_array(good, "good", 4, min_shape=(1, 1, 1, 1))
    if stack.shape[1] > MAX_CHANNELS:
        raise ValueError(f"good: {stack.shape[1]} channels, at most {MAX_CHANNELS} supported")
    if not (np.isfinite(k) and k > 0):
        raise ValueError(f"k must be a positive number of robust sigmas, got {k}")
    stack = np.ascontiguousarray(stack, dtype=np.float32)
    center = np.median(stack, axis=0).astype(np.float32)
    per_pixel = mad_sigma(stack, center=center, axis=0).astype(np.float32)
    # With few parts (the thesis used three) one pixel's MAD is a poor estimate
    # of the spread; the 5 x 5 median of it pools 25 pixels' worth of parts
    # while staying local (a reflection band's spread is not the background's).
    for c in range(per_pixel.shape[0]):
        per_pixel[c] = cv2.medianBlur(np.ascontiguousarray(per_pixel[c]), 5)
    # Per-channel floors from differences between pairs of parts, pooled over
    # all pixels: g_i - g_j has sigma*sqrt(2) for any pixel, with no bias from
    # the median sample's own zero deviation, and a few defects do not move it.
    n_parts = stack.shape[0]
    pairs = [(i, j) for i in range(n_parts) for j in range(i + 1, n_parts)]
    floor = np.zeros(stack.shape[1], dtype=np.float32)
    rel = np.zeros(stack.shape[1], dtype=np.float32)
    tiny = float(np.finfo(np.float32).eps) * max(float(np.abs(center).max(initial=0.0)), 1.0)
    for c in range(stack.shape[1]):
        if pairs:
            d = np.stack([np.abs(stack[i, c] - stack[j, c]) for i, j in pairs])
            floor[c] = mad_sigma(d, center=0.0) / np.sqrt(2.0)
            # Part-to-part variation of a reflection scales with its brightness
            # (a slightly different surface or source gain moves the whole zone):
            # the relative spread over the channel's bright pixels is a second floor.
            bright = np.abs(center[c]) > 10.0 * max(float(floor[c]), tiny)
            if bright.any():
                rel[c] = mad_sigma(d[:, bright] / np.abs(center[c][bright]), center=0.0)
                rel[c] /= np.sqrt(2.0)
    # A lot of identical images (a noiseless simulation) has zero spread: keep
    # every sample then, rather than rejecting on float rounding.
    floor = np.maximum(floor, tiny).astype(np.float32)
    spread = np.maximum(per_pixel, floor[:, None, None])
    spread = np.maximum(spread, rel[:, None, None] * np.abs(center))
    limit = (k * spread).astype(np.float32)
    mean = np.empty_like(center)
    kept = np.empty(center.shape, dtype=np.int16)
    _k.trimmed_mean(stack, center, limit, mean, kept)
    return NoiseEstimate(mean=mean, kept=kept, sigma_floor=floor)


def noise_indicator(mu, threshold, *, guard_px: int = 0) -> np.ndarray:
    """Indicator v of the reflection-free pixels per channel (Eq. 6.33).

    Parameters
    ----------
    mu : array_like of shape (C, M, N)
        Learned mean noise component mu_hat.
    threshold : float or array_like of shape (C,)
        t: a pixel is usable in channel c where mu_hat_c < t (one value for
        every channel, or one per channel), in the units of ``mu``.
    guard_px : int, keyword-only
        Grow each channel's reflection zones by this many pixels (a disk), so
        that a part placed slightly off the taught pose does not bring a
        reflection edge into a "usable" pixel; 0 is the thesis's Eq. 6.33.

    Returns
    -------
    ndarray of shape (C, M, N), bool
        True where the channel is used.

    Raises
    ------
    ValueError
        Bad shapes, NaN/inf, a non-finite threshold, negative ``guard_px``.

    Examples
    --------
    >>> import numpy as np
    >>> mu = np.zeros((2, 1, 3), np.float32); mu[0, 0, 1] = 9.0
    >>> noise_indicator(mu, 5.0).astype(int).tolist()
    [[[1, 0, 1]], [[1, 1, 1]]]
    """
    mu = _channels(mu, "mu")
    t = np.asarray(threshold, dtype=np.float64)
    if t.ndim == 0:
        t = np.full(mu.shape[0], float(t))
    if t.shape != (mu.shape[0],):
        raise ValueError(
            f"threshold must be a scalar or have shape ({mu.shape[0]},), got {t.shape}"
        )
    if not np.isfinite(t).all():
        raise ValueError("threshold must be finite")
    if int(guard_px) != guard_px or guard_px < 0 or guard_px > 64:
        raise ValueError(f"guard_px must be an integer in 0..64, got {guard_px}")
    v = mu < t[:, None, None]
    if guard_px:
        r = int(guard_px)
        yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
        disk = (yy * yy + xx * xx) <= r * r
        for c in range(v.shape[0]):
            v[c] = ~ndimage.binary_dilation(~v[c], structure=disk)
    return v


def _normalise(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w = np.ascontiguousarray(w, dtype=np.float32)
    out = np.empty_like(w)
    total = np.empty(w.shape[1:], dtype=np.float64)
    _k.normalise_weights(w, out, total)
    return out, total


def selective_weights(v) -> np.ndarray:
    """Normalised weights of the noise-based selective fusion: v_c / sum_c v_c (Eq. 6.34).

    Parameters
    ----------
    v : array_like of shape (C, M, N), bool
        Indicator from ``noise_indicator``.

    Returns
    -------
    ndarray of shape (C, M, N), float32
        Weights summing to 1 over the channels where any channel is usable,
        0 where none is (those pixels cannot be inspected).
    """
    v = np.asarray(v)
    if v.dtype != bool:
        raise ValueError(f"v must be a bool indicator, got dtype {v.dtype}")
    v = _channels(v.astype(np.float32), "v")
    return _normalise(v)[0]


def snr_weights(snr, v) -> np.ndarray:
    """Normalised weights of the SNR-weighted fusion: SNR_c v_c / sum_c SNR_c v_c (Eq. 6.39).

    Parameters
    ----------
    snr : array_like of shape (C, M, N)
        Interpolated SNR per channel and pixel (``interpolate_supports`` of
        ``snr_at_supports``), >= 0.
    v : array_like of shape (C, M, N), bool
        Indicator from ``noise_indicator``.

    Returns
    -------
    ndarray of shape (C, M, N), float32
        Weights summing to 1 over the channels where some usable channel has
        a positive SNR, 0 elsewhere.
    """
    snr = _channels(snr, "snr")
    v = np.asarray(v)
    if v.dtype != bool:
        raise ValueError(f"v must be a bool indicator, got dtype {v.dtype}")
    _same_shape(snr, v, "snr", "v")
    if (snr < 0).any():
        raise ValueError("snr must be >= 0 (a power ratio)")
    return _normalise(np.where(v, snr, 0).astype(np.float32))[0]


#: Fixed-point scale of packed (uint16) weights: w = packed / WEIGHT_SCALE.
WEIGHT_SCALE = 65535


def pack_weights(weights) -> np.ndarray:
    """Normalised weights as uint16 fixed point (w x 65535, rounded) for ``fuse``.

    The fusion reads the image and the weights once per part; 16-bit weights
    cut that traffic by a third (a 12-bit uint16 image + uint16 weights),
    at a weight resolution of 1.5e-5 - far below a 12-bit camera's step.

    Parameters
    ----------
    weights : array_like of shape (C, M, N)
        Weights in [0, 1] (``selective_weights`` / ``snr_weights``).

    Returns
    -------
    ndarray of shape (C, M, N), uint16
    """
    w = _channels(weights, "weights")
    if w.size and (float(w.min()) < 0 or float(w.max()) > 1.0 + 1e-6):
        raise ValueError("weights must lie in [0, 1] to be packed (normalise them first)")
    return np.rint(np.clip(w, 0.0, 1.0) * WEIGHT_SCALE).astype(np.uint16)


def fuse(g, weights) -> np.ndarray:
    """Fused image sum_c g_c w_c for normalised weights (the kernel of Eq. 6.34 and 6.39).

    Parameters
    ----------
    g : array_like of shape (C, M, N)
        C-channel image of the part (uint8/uint16/float32/float64, finite).
    weights : array_like of shape (C, M, N), float32 or uint16
        From ``selective_weights`` or ``snr_weights`` (float32), or those
        packed by ``pack_weights`` (uint16, read as w / 65535).

    Returns
    -------
    ndarray of shape (M, N), float32
        The fused inspection image; 0 where every weight is 0.

    Examples
    --------
    >>> import numpy as np
    >>> g = np.stack([np.full((2, 2), 4.0), np.full((2, 2), 100.0)]).astype(np.float32)
    >>> v = np.stack([np.ones((2, 2), bool), np.zeros((2, 2), bool)])
    >>> fuse(g, selective_weights(v)).tolist()
    [[4.0, 4.0], [4.0, 4.0]]
    """
    g = _channels(g, "g")
    w = np.asarray(weights)
    if w.dtype == np.uint16:
        scale = 1.0 / WEIGHT_SCALE
    else:
        scale = 1.0
        if w.dtype != np.float32:
            w = w.astype(np.float32)
    w = _channels(w, "weights")
    _same_shape(g, w, "g", "weights")
    if g.dtype.kind == "f" and g.dtype != np.float32:
        g = g.astype(np.float32)
    g = np.ascontiguousarray(g)
    w = np.ascontiguousarray(w)
    out = np.empty(g.shape[1:], dtype=np.float32)
    _k.weighted_sum(g, w, np.float32(scale), out)
    return out


def fuse_noise_selective(g, v) -> np.ndarray:
    """Noise-based selective channel fusion g'(x) of Eq. 6.34.

    Parameters
    ----------
    g : array_like of shape (C, M, N)
        C-channel image.
    v : array_like of shape (C, M, N), bool
        Indicator of Eq. 6.33.

    Returns
    -------
    ndarray of shape (M, N), float32
        Mean of the usable channels per pixel, 0 where none is usable.
    """
    return fuse(g, selective_weights(v))


def fuse_snr_weighted(g, snr, v) -> np.ndarray:
    """SNR-based weighted channel fusion g'(x) of Eq. 6.39.

    Parameters
    ----------
    g : array_like of shape (C, M, N)
        C-channel image.
    snr : array_like of shape (C, M, N)
        Interpolated SNR (Eq. 6.38).
    v : array_like of shape (C, M, N), bool
        Indicator of Eq. 6.33.

    Returns
    -------
    ndarray of shape (M, N), float32
    """
    return fuse(g, snr_weights(snr, v))


def _supports(supports, shape: tuple[int, int]) -> np.ndarray:
    s = as_real_array(supports, "supports", 2, min_shape=(1, 2))
    if s.shape[1] != 2:
        raise ValueError(f"supports must have shape (K, 2) of (row, col), got {s.shape}")
    s = s.astype(np.float64)
    h, w = shape
    outside = (s[:, 0] < 0) | (s[:, 0] > h - 1) | (s[:, 1] < 0) | (s[:, 1] > w - 1)
    if outside.any():
        raise ValueError(
            f"supports: {int(outside.sum())} position(s) outside the image of shape {shape}, "
            f"first {s[outside][0].tolist()}"
        )
    return s


def _disk_mean(img: np.ndarray, centers: np.ndarray, radius: float) -> np.ndarray:
    """Mean of ``img`` (C, M, N) over the disk of ``radius`` px around each centre -> (K, C)."""
    c_count, h, w = img.shape
    r = int(np.ceil(radius))
    out = np.empty((centers.shape[0], c_count), dtype=np.float64)
    for i, (cy, cx) in enumerate(centers):
        y0, y1 = max(0, int(np.floor(cy)) - r), min(h, int(np.ceil(cy)) + r + 1)
        x0, x1 = max(0, int(np.floor(cx)) - r), min(w, int(np.ceil(cx)) + r + 1)
        yy, xx = np.mgrid[y0:y1, x0:x1]
        inside = (yy - cy) ** 2 + (xx - cx) ** 2 <= radius * radius
        if not inside.any():  # a radius below half a pixel still takes the nearest pixel
            inside[round(cy) - y0, round(cx) - x0] = True
        out[i] = img[:, y0:y1, x0:x1][:, inside].mean(axis=1)
    return out


def snr_at_supports(
    signal_image,
    mu,
    supports,
    *,
    signal_radius_px: float,
    noise_radius_px: float,
    noise_floor=None,
) -> np.ndarray:
    """SNR per channel at the signal sample's support positions (Eq. 6.35-6.37).

    The signal component of the signal sample is estimated as
    s_hat = max(g_sample - mu_hat, 0): what its artificial defects add over
    the learned noise component. P_signal (6.35) is the mean of s_hat over
    the disk U_s of ``signal_radius_px`` around each support; P_noise (6.36)
    the mean of mu_hat over the disk U_n of ``noise_radius_px``. Where a
    channel has no reflection near a support, mu_hat is the dark background
    and P_noise would be ~0: the noise power is floored at ``noise_floor``
    (the sensor's own noise) so that the ratio stays finite and comparable
    between channels.

    Parameters
    ----------
    signal_image : array_like of shape (C, M, N)
        C-channel image of the signal sample, registered to ``mu``.
    mu : array_like of shape (C, M, N)
        Learned mean noise component (``learn_noise(...).mean``).
    supports : array_like of shape (K, 2)
        (row, col) pixel positions of the artificial defects, inside the image.
    signal_radius_px, noise_radius_px : float, keyword-only
        Radii of U_s and U_n in pixels, > 0.
    noise_floor : float or array_like of shape (C,), optional
        Lower bound of P_noise; default: per channel 1.4826 x MAD of
        ``signal_image - mu`` over the image (the image noise), at least
        1e-6 of the image's peak.

    Returns
    -------
    ndarray of shape (K, C), float64
        SNR_c at each support (Eq. 6.37), >= 0.

    Raises
    ------
    ValueError
        Shape mismatch, supports outside the image, radii not positive.
    """
    g = _channels(signal_image, "signal_image").astype(np.float32)
    mu = _channels(mu, "mu").astype(np.float32)
    _same_shape(g, mu, "signal_image", "mu")
    s = _supports(supports, g.shape[1:])
    for name, r in (("signal_radius_px", signal_radius_px), ("noise_radius_px", noise_radius_px)):
        if not (np.isfinite(r) and 0 < r <= 256):
            raise ValueError(f"{name} must be in (0, 256] pixels, got {r}")
    residual = g - mu
    if noise_floor is None:
        floor = mad_sigma(residual.reshape(g.shape[0], -1), axis=1).astype(np.float64)
        floor = np.maximum(floor, 1e-6 * max(float(np.abs(g).max()), 1e-12))
    else:
        floor = np.asarray(noise_floor, dtype=np.float64)
        if floor.ndim == 0:
            floor = np.full(g.shape[0], float(floor))
        if floor.shape != (g.shape[0],) or not (np.isfinite(floor).all() and (floor > 0).all()):
            raise ValueError(
                f"noise_floor must be > 0, a scalar or shape ({g.shape[0]},), got {noise_floor!r}"
            )
    s_hat = np.maximum(residual, 0.0)
    p_signal = _disk_mean(s_hat, s, float(signal_radius_px))
    p_noise = _disk_mean(mu, s, float(noise_radius_px))
    return p_signal / np.maximum(p_noise, floor[None, :])


def interpolate_supports(values, supports, shape) -> np.ndarray:
    """Interpolate per-support values to every pixel (Eq. 6.38).

    Piecewise-linear over the Delaunay triangulation of the supports (on a
    Cartesian grid of supports this is bilinear up to the choice of the
    diagonal), nearest support outside their convex hull.

    Parameters
    ----------
    values : array_like of shape (K, C)
        One value per support and channel (``snr_at_supports``).
    supports : array_like of shape (K, 2)
        (row, col) pixel positions.
    shape : tuple of int (M, N)
        Image shape.

    Returns
    -------
    ndarray of shape (C, M, N), float32
    """
    m, n = (int(shape[0]), int(shape[1]))
    if m < 1 or n < 1:
        raise ValueError(f"shape must be positive (M, N), got {shape}")
    s = _supports(supports, (m, n))
    vals = as_real_array(values, "values", 2, min_shape=(1, 1)).astype(np.float64)
    if vals.shape[0] != s.shape[0]:
        raise ValueError(f"values has {vals.shape[0]} rows, supports {s.shape[0]}")
    yy, xx = np.mgrid[0:m, 0:n]
    q = np.column_stack([yy.ravel(), xx.ravel()]).astype(np.float64)
    nearest = NearestNDInterpolator(s, vals)
    if s.shape[0] >= 3 and np.linalg.matrix_rank(s - s.mean(axis=0)) == 2:
        out = LinearNDInterpolator(s, vals, fill_value=np.nan)(q)
        hole = np.isnan(out[:, 0])
        if hole.any():
            out[hole] = nearest(q[hole])
    else:  # collinear or too few supports: no triangulation exists
        out = nearest(q)
    return np.ascontiguousarray(out.T.reshape(vals.shape[1], m, n), dtype=np.float32)


def shift_channels(a, shift_px, *, order: int = 1, cval: float = 0.0) -> np.ndarray:
    """Shift every channel of a taught image by (d_row, d_col) pixels.

    Used to register taught weights / mu_hat to a part found off its taught
    pose (the fusion is very sensitive to misalignment, thesis Sec. 6.3.5).

    Parameters
    ----------
    a : array_like of shape (C, M, N)
    shift_px : (float, float)
        Shift along rows and columns; positive moves content down / right.
    order : int, keyword-only
        Spline order (0 nearest, 1 bilinear).
    cval : float, keyword-only
        Value brought in from outside.

    Returns
    -------
    ndarray of shape (C, M, N), same dtype as ``a`` (bool stays bool, nearest).
    """
    arr = _channels(a, "a") if np.asarray(a).dtype != bool else np.asarray(a)
    dy, dx = (float(shift_px[0]), float(shift_px[1]))
    if not (np.isfinite(dy) and np.isfinite(dx)):
        raise ValueError(f"shift_px must be finite, got {shift_px}")
    if arr.dtype == bool:
        out = ndimage.shift(arr.astype(np.uint8), (0.0, dy, dx), order=0, cval=int(bool(cval)))
        return out.astype(bool)
    out = ndimage.shift(arr.astype(np.float32), (0.0, dy, dx), order=order, cval=cval)
    return out.astype(arr.dtype, copy=False)


def _ncc(a: np.ndarray, b: np.ndarray) -> float:
    value = normalised_correlation(a, b)
    return 0.0 if value is None else value  # a flat overlap matches nothing


def estimate_shift(reference, image, *, scale: float | None = None,
                   refine_px: int = 2) -> tuple[float, float, float]:
    """Lateral shift of ``image`` against ``reference``: windowed phase correlation, then
    the best whole-sample overlap near it.

    Both are all-channel (bright-sum) images of a part: the reflection and ripple
    pattern a good part shows is fixed to the part, so the correlation peak gives where
    the part lies relative to the taught one. The images are contrast-compressed first
    (``log(1 + I/scale)``) so that a few saturated reflections do not outweigh the
    pattern, and a Hann window suppresses the field's border. Phase correlation gives the
    shift anywhere in the field; as part of a dark-field image does not move with the
    part (reflections of sources at a finite distance), its sub-pixel peak is biased
    toward zero, so the shift is refined to the whole-sample shift of largest normalised
    cross-correlation within ``refine_px`` of it (the overlap, border ``refine_px`` + the
    shift left out), with a parabola through the neighbours for the sub-sample part.

    Parameters
    ----------
    reference, image : array_like of shape (M, N), real, finite
    scale : float, optional
        Intensity above which the images are compressed (default: the reference's
        90th percentile of positive values).
    refine_px : int, optional
        Half-width of the whole-sample refinement (0: the phase correlation alone).

    Returns
    -------
    (d_row, d_col, match) : (float, float, float)
        The shift of ``image`` relative to ``reference`` (positive: content moved down /
        right) and the normalised cross-correlation of the compressed images at the
        whole-sample shift found, in [-1, 1] (near 1 for the same part; near 0 when the
        two do not match: no part, another part, or a shift beyond the field).
    """
    ref = as_real_array(reference, "reference", 2, min_shape=(4, 4)).astype(np.float64)
    cur = as_real_array(image, "image", 2, min_shape=(4, 4)).astype(np.float64)
    if ref.shape != cur.shape:
        raise ValueError(f"reference {ref.shape} and image {cur.shape} must have one shape")
    if scale is None:
        pos = ref[ref > 0]
        scale = float(np.percentile(pos, 90)) if pos.size else 1.0
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be positive and finite, got {scale}")
    if not 0 <= int(refine_px) <= 16:
        raise ValueError(f"refine_px must lie in [0, 16], got {refine_px}")
    a = np.log1p(np.clip(ref, 0, None) / scale)
    b = np.log1p(np.clip(cur, 0, None) / scale)
    window = cv2.createHanningWindow((a.shape[1], a.shape[0]), cv2.CV_64F)
    (dx, dy), _ = cv2.phaseCorrelate(a, b, window)
    r = int(refine_px)
    h, w = a.shape
    c0 = (round(dy), round(dx))
    scores: dict[tuple[int, int], float] = {}
    for sy in range(c0[0] - r - 1, c0[0] + r + 2):
        for sx in range(c0[1] - r - 1, c0[1] + r + 2):
            m = r + 1 + max(abs(sy), abs(sx))
            if 2 * m >= min(h, w) - 2:
                continue  # no overlap left: a shift beyond the field
            # image(p) ≈ reference(p − s): compare the overlap away from the border
            scores[(sy, sx)] = _ncc(a[m - sy:h - m - sy, m - sx:w - m - sx],
                                    b[m:h - m, m:w - m])
    inner = [k for k in scores if abs(k[0] - c0[0]) <= r and abs(k[1] - c0[1]) <= r]
    if not inner:
        return float(dy), float(dx), 0.0
    if r == 0:
        return float(dy), float(dx), scores[c0]
    by, bx = max(inner, key=lambda k: scores[k])

    def vertex(lo: float | None, mid: float, hi: float | None) -> float:
        if lo is None or hi is None:
            return 0.0
        den = lo - 2 * mid + hi
        return float(np.clip(0.5 * (lo - hi) / den, -0.5, 0.5)) if den < 0 else 0.0

    fy = vertex(scores.get((by - 1, bx)), scores[(by, bx)], scores.get((by + 1, bx)))
    fx = vertex(scores.get((by, bx - 1)), scores[(by, bx)], scores.get((by, bx + 1)))
    return by + fy, bx + fx, scores[(by, bx)]

"""Coded and multiplexed illumination: Gray/binary code decoding, Hadamard S-matrix multiplexing.

Two acquisition tricks share this module because both turn a series of camera
images under structured display patterns into per-pixel information:

* **Coded series** (thesis Alg. 3.1, used for the light-field-generator
  calibration and the inverse light-field teach): every display pixel's
  coordinate is sent bit by bit. Each bit is shown as a pattern *and* its
  complement, and a camera pixel's bit is decided by comparing the two images
  of that pixel. That removes the global threshold ``t`` of Alg. 3.1: ambient
  light, vignetting and the part's own transmission cancel, and a pixel whose
  pattern and complement differ by less than the noise is reported invalid
  instead of being decoded to a wrong coordinate. Gray code is the default
  because a camera pixel that straddles two neighbouring display pixels then
  differs in one bit only, so its error stays within one pixel; plain binary is
  kept as an option (see the benchmark in ``docs/benchmarks.md``).
* **Hadamard multiplexing** (thesis 4.3.2 and 4.5, [Sch07]): instead of one
  display pixel at a time, about half of the sources are on in every image
  (rows of the S-matrix) and the single-source images are recovered by the
  inverse S-matrix. For a noise that does not depend on the signal this gains
  ``(n + 1) / (2 √n)`` in SNR. The inverse is applied with a fast Walsh-Hadamard
  transform (``O(n log n)`` per camera pixel) instead of a dense matrix.

Conventions: coordinates are 0-based; bit plane 0 is the most significant bit,
as in Alg. 3.1 (``bin(u)_i`` "beginning at the most significant bit").
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import scipy.sparse as sp

from pipeline.robust import mad_sigma

__all__ = [
    "code_bit_count",
    "coded_bit_planes",
    "decode_coded_series",
    "demultiplex",
    "gray_decode",
    "gray_encode",
    "hadamard_matrix",
    "multiplex_patterns",
    "noise_sigma_from_differences",
    "s_matrix_order",
    "transport_from_multiplexed",
    "transport_from_scan",
]

Code = Literal["gray", "binary"]
Order = Literal["natural", "sequency"]
Noise = Literal["pixel", "global"]


# ---------------------------------------------------------------------------
# Gray / binary codes
# ---------------------------------------------------------------------------


def code_bit_count(size: int) -> int:
    """Number of bit planes ``⌈log2 size⌉`` (at least 1) that encode ``0 .. size-1``.

    Parameters
    ----------
    size : int
        Number of coordinates along one display axis (U or V), ``>= 1``.

    Returns
    -------
    int
    """
    if int(size) != size or size < 1:
        raise ValueError(f"code size must be a positive integer, got {size!r}")
    return max(1, int(size - 1).bit_length())


def gray_encode(values: np.ndarray) -> np.ndarray:
    """Reflected binary Gray code ``g = b XOR (b >> 1)`` of non-negative integers.

    Parameters
    ----------
    values : ndarray of int, any shape

    Returns
    -------
    ndarray of the same shape and integer dtype
    """
    b = _integers(values, "gray_encode")
    if b.size and b.min() < 0:
        raise ValueError("gray_encode needs non-negative integers")
    return b ^ (b >> 1)


def gray_decode(codes: np.ndarray) -> np.ndarray:
    """Inverse of :func:`gray_encode` (prefix XOR of the bits), same shape and dtype."""
    b = _integers(codes, "gray_decode").copy()
    shift = 1
    bits = 8 * b.dtype.itemsize
    while shift < bits:
        b ^= b >> shift
        shift <<= 1
    return b


def _integers(x: np.ndarray, who: str) -> np.ndarray:
    a = np.asarray(x)
    if not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"{who} needs integers, got dtype {a.dtype}")
    return a


def coded_bit_planes(size: int, *, code: Code = "gray") -> np.ndarray:
    """Bit planes of the coded series along one display axis.

    Parameters
    ----------
    size : int
        Number of display coordinates along the axis (U for ``u``, V for ``v``).
    code : {"gray", "binary"}

    Returns
    -------
    planes : ndarray of bool, shape (B, size)
        ``planes[i, u]`` is bit ``i`` (0 = most significant) of the code of
        coordinate ``u``; ``B = code_bit_count(size)``. Display pattern ``i`` for
        axis ``u`` turns on the columns where ``planes[i]`` is true, its
        complement the others.
    """
    _check_code(code)
    n_bits = code_bit_count(size)
    u = np.arange(size, dtype=np.int64)
    c = gray_encode(u) if code == "gray" else u
    shifts = np.arange(n_bits - 1, -1, -1, dtype=np.int64)
    return ((c[None, :] >> shifts[:, None]) & 1).astype(bool)


def decode_coded_series(
    patterns: np.ndarray,
    complements: np.ndarray,
    *,
    size: int,
    noise_sigma: float | np.ndarray,
    code: Code = "gray",
    k: float = 3.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Decode the display coordinate seen by every camera pixel from a coded series.

    Parameters
    ----------
    patterns : ndarray, shape (B, H, W)
        Camera images under bit pattern ``i`` (bit 0 = most significant),
        ``B = code_bit_count(size)``.
    complements : ndarray, shape (B, H, W)
        Camera images under the complement of each pattern.
    size : int
        Number of display coordinates along the coded axis; decoded codes
        ``>= size`` cannot come from the display and are marked invalid.
    noise_sigma : float or ndarray of shape (H, W)
        Standard deviation of the noise of one camera frame (same units as the
        images), e.g. from :func:`noise_sigma_from_differences` or the camera's
        noise model.
    code : {"gray", "binary"}
    k : float
        A bit is trusted where ``|pattern - complement| >= k · √2 · noise_sigma``
        (the difference of two frames has ``√2`` times the frame noise).

    Returns
    -------
    coordinate : ndarray of int32, shape (H, W)
        Decoded display coordinate, ``-1`` where invalid.
    valid : ndarray of bool, shape (H, W)
        Every bit was decided above the noise and the code is inside the display.

    Notes
    -----
    Bit ``i`` of a camera pixel is ``pattern_i > complement_i``: a pixel lit by a
    display pixel whose bit is one is brighter under the pattern than under its
    complement, whatever its absolute brightness. No global threshold is used.
    """
    _check_code(code)
    p = np.asarray(patterns, dtype=np.float32)
    c = np.asarray(complements, dtype=np.float32)
    if p.ndim != 3 or p.shape != c.shape:
        raise ValueError(
            f"patterns and complements must both have shape (B, H, W), got {p.shape} and {c.shape}"
        )
    n_bits = code_bit_count(size)
    if p.shape[0] != n_bits:
        raise ValueError(
            f"a coded series for size {size} has {n_bits} bit planes, got {p.shape[0]} images"
        )
    if k <= 0:
        raise ValueError(f"k must be positive, got {k}")
    sigma = np.asarray(noise_sigma, dtype=np.float32)
    if sigma.ndim not in (0, 2) or (sigma.ndim == 2 and sigma.shape != p.shape[1:]):
        raise ValueError(
            f"noise_sigma must be a scalar or shape {p.shape[1:]}, got shape {sigma.shape}"
        )
    if np.any(sigma < 0) or not np.all(np.isfinite(sigma)):
        raise ValueError("noise_sigma must be finite and non-negative")
    diff = p - c
    bits = diff > 0
    # A bit that is not clearly decided means the pixel sees no display light,
    # or sees two display pixels that differ in this bit: decoding it would give
    # a coordinate that does not exist.
    decided = np.abs(diff) >= np.float32(k * np.sqrt(2.0)) * sigma
    valid = decided.all(axis=0)
    weights = (1 << np.arange(n_bits - 1, -1, -1, dtype=np.int64))[:, None, None]
    value = (bits.astype(np.int64) * weights).sum(axis=0)
    if code == "gray":
        value = gray_decode(value)
    valid &= value < size
    out = np.where(valid, value, -1).astype(np.int32)
    return out, valid


def noise_sigma_from_differences(a: np.ndarray, b: np.ndarray) -> float:
    """Robust frame-noise estimate from two frames of the same static scene.

    Parameters
    ----------
    a, b : ndarray, shape (H, W)
        Two frames under identical illumination (e.g. two dark frames).

    Returns
    -------
    float
        ``1.4826 · MAD(a - b) / √2``: the standard deviation of one frame's noise,
        insensitive to a few hot pixels.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 2:
        raise ValueError(f"need two frames of the same shape (H, W), got {a.shape}, {b.shape}")
    return float(mad_sigma(a - b) / np.sqrt(2.0))


def _check_code(code: str) -> None:
    if code not in ("gray", "binary"):
        raise ValueError(f"code must be 'gray' or 'binary', got {code!r}")


# ---------------------------------------------------------------------------
# Hadamard / Walsh multiplexing (S-matrix)
# ---------------------------------------------------------------------------


def hadamard_matrix(order: int, *, ordering: Order = "natural") -> np.ndarray:
    """Sylvester Hadamard matrix of ±1.

    Parameters
    ----------
    order : int
        A power of two.
    ordering : {"natural", "sequency"}
        ``"sequency"`` sorts the rows by their number of sign changes (Walsh order).

    Returns
    -------
    ndarray of int8, shape (order, order)
    """
    if order < 1 or order & (order - 1):
        raise ValueError(f"Hadamard order must be a power of two, got {order}")
    h = np.ones((1, 1), dtype=np.int8)
    while h.shape[0] < order:
        h = np.block([[h, h], [h, -h]])
    if ordering == "sequency":
        h = h[_sequency_permutation(order)]
    elif ordering != "natural":
        raise ValueError(f"ordering must be 'natural' or 'sequency', got {ordering!r}")
    return h


def _sequency_permutation(order: int) -> np.ndarray:
    # Natural row r of a Sylvester matrix has sequency gray^{-1}(bitreverse(r));
    # compute it directly from the sign changes to stay obviously right.
    h = np.ones((1, 1), dtype=np.int8)
    while h.shape[0] < order:
        h = np.block([[h, h], [h, -h]])
    changes = np.count_nonzero(np.diff(h, axis=1), axis=1)
    return np.argsort(changes, kind="stable")


def s_matrix_order(n_sources: int) -> int:
    """Smallest S-matrix order ``n = 2^k - 1 >= n_sources`` (= number of images).

    Parameters
    ----------
    n_sources : int

    Returns
    -------
    int
    """
    if int(n_sources) != n_sources or n_sources < 1:
        raise ValueError(f"n_sources must be a positive integer, got {n_sources!r}")
    n = 1
    while n < n_sources:
        n = 2 * n + 1
    return n


def multiplex_patterns(n_sources: int, *, ordering: Order = "natural") -> np.ndarray:
    """S-matrix illumination patterns for ``n_sources`` sources.

    Parameters
    ----------
    n_sources : int
        Number of light sources (display pixels or angle pixels) to multiplex.
    ordering : {"natural", "sequency"}

    Returns
    -------
    patterns : ndarray of bool, shape (n, n_sources)
        ``patterns[i, q]``: source ``q`` is on in image ``i``; ``n =
        s_matrix_order(n_sources)`` images, each with about half the sources on.
        Sources beyond ``n_sources`` in the S-matrix do not exist (always dark),
        which the demultiplexing handles exactly.
    """
    n = s_matrix_order(n_sources)
    h = hadamard_matrix(n + 1)
    rows = np.arange(1, n + 1)
    if ordering == "sequency":
        rows = _sequency_permutation(n + 1)[1:]
    elif ordering != "natural":
        raise ValueError(f"ordering must be 'natural' or 'sequency', got {ordering!r}")
    s = h[rows][:, 1:] < 0  # S = (1 - H')/2
    return s[:, :n_sources].copy()


def demultiplex(
    measurements: np.ndarray, n_sources: int, *, ordering: Order = "natural"
) -> np.ndarray:
    """Recover single-source images from S-matrix multiplexed images.

    Parameters
    ----------
    measurements : ndarray, shape (n, ...)
        Image ``i`` taken under ``multiplex_patterns(n_sources)[i]``, dark level
        already subtracted; trailing axes are camera pixels of any shape.
    n_sources : int
    ordering : {"natural", "sequency"}
        The ordering the patterns were generated with.

    Returns
    -------
    ndarray of float32, shape (n_sources, ...)

    Notes
    -----
    With ``S = (J - H')/2`` (``H'`` the Sylvester matrix without its first row and
    column), ``S⁻¹ = 2/(n+1) (2Sᵀ - J) = -2/(n+1) H'``. ``H' y`` is the fast
    Walsh-Hadamard transform of ``[0, y]`` without its first element.
    """
    y = np.asarray(measurements, dtype=np.float32)
    n = s_matrix_order(n_sources)
    if y.ndim < 1 or y.shape[0] != n:
        raise ValueError(
            f"{n_sources} sources need {n} multiplexed images, got shape {y.shape}"
        )
    if ordering == "sequency":
        perm = _sequency_permutation(n + 1)[1:] - 1
        natural = np.empty_like(y)
        natural[perm] = y
        y = natural
    elif ordering != "natural":
        raise ValueError(f"ordering must be 'natural' or 'sequency', got {ordering!r}")
    tail = y.shape[1:]
    flat = y.reshape(n, -1)
    padded = np.zeros((n + 1, flat.shape[1]), dtype=np.float32)
    padded[1:] = flat
    transformed = _fwht(padded)
    x = transformed[1 : n_sources + 1] * np.float32(-2.0 / (n + 1))
    return x.reshape((n_sources, *tail))


def _fwht(a: np.ndarray) -> np.ndarray:
    """Fast Walsh-Hadamard transform along axis 0 (natural order): ``H @ a``."""
    n = a.shape[0]
    m = a.shape[1]
    out = a.copy()
    h = 1
    while h < n:
        b = out.reshape(n // (2 * h), 2, h, m)
        s = b[:, 0] + b[:, 1]
        d = b[:, 0] - b[:, 1]
        b[:, 0] = s
        b[:, 1] = d
        h *= 2
    return out


# ---------------------------------------------------------------------------
# Transport-matrix acquisition
# ---------------------------------------------------------------------------


def transport_from_scan(
    images: np.ndarray,
    *,
    dark: np.ndarray | None = None,
    noise_sigma: float | np.ndarray | None = None,
    k: float = 4.0,
    noise: Noise = "global",
) -> tuple[sp.csr_matrix, float | np.ndarray]:
    """Light transport matrix from single-source images (one source on per image).

    Parameters
    ----------
    images : ndarray, shape (P, H, W)
        Image ``q`` with only source ``q`` on (column ``q`` of ``T``).
    dark : ndarray of shape (H, W), optional
        Image with every source off, subtracted first.
    noise_sigma : float or ndarray of shape (H, W), optional
        Noise of one frame where a source is dark (read and dark-current noise);
        estimated from the data when omitted (most entries of a transport matrix
        are zero, so the median absolute entry is set by the noise).
    k : float
        Entries below ``k`` times the entry noise are dropped (stored zero).
    noise : {"global", "pixel"}
        When estimating: once for the whole matrix (the zero entries of a scan
        carry only the dark noise, the same everywhere) or per camera pixel.

    Returns
    -------
    transport : scipy.sparse.csr_matrix of float32, shape (H*W, P)
    entry_sigma : float or ndarray of float32, shape (H*W,)
        Noise of one entry of ``transport`` (per row for ``noise="pixel"``).
    """
    g = _dark_subtracted(images, dark)
    p = g.shape[0]
    cols = g.reshape(p, -1)
    if noise_sigma is not None:
        given = _frame_sigma(noise_sigma, g.shape[1:])
        sigma = given if given.ndim else float(given)
    else:
        sigma = _entry_sigma(cols, None, noise)
    return _sparsify_columns(cols, k * np.asarray(sigma)), sigma


def transport_from_multiplexed(
    images: np.ndarray,
    n_sources: int,
    *,
    dark: np.ndarray | None = None,
    noise_sigma: float | np.ndarray | None = None,
    k: float = 4.0,
    ordering: Order = "natural",
    noise: Noise = "pixel",
    block_pixels: int = 4096,
) -> tuple[sp.csr_matrix, float | np.ndarray]:
    """Light transport matrix from S-matrix multiplexed images.

    Parameters
    ----------
    images : ndarray, shape (n, H, W)
        Images under ``multiplex_patterns(n_sources, ordering=ordering)``.
    n_sources : int
        Number of sources P (columns of ``T``).
    dark : ndarray of shape (H, W), optional
        Image with every source off, subtracted first (otherwise the dark level
        adds ``2 · dark / (n+1)`` to every entry).
    noise_sigma : float or ndarray of shape (H, W), optional
        Noise of one multiplexed *frame*, best per pixel from the camera's noise
        model and the mean multiplexed signal (shot noise makes bright camera
        pixels noisier in every multiplexed image, so one global level lets noise
        entries through exactly where the light is, and ScatterWidth — the
        distance to the farthest entry — jumps there). The noise of a
        demultiplexed entry is ``noise_sigma · 2√n / (n+1)``. Estimated from the
        demultiplexed data when omitted.
    k : float
        Entries below ``k`` times the entry noise are dropped.
    ordering : {"natural", "sequency"}
    noise : {"pixel", "global"}
        When estimating: per camera pixel (the median absolute entry of its row;
        biased high on rows where most sources contribute, i.e. on strongly
        scattering pixels — prefer ``noise_sigma`` from a noise model) or once.
    block_pixels : int
        Camera pixels demultiplexed at a time (bounds the dense scratch memory
        to ``n_sources · block_pixels`` floats).

    Returns
    -------
    transport, entry_sigma
        As :func:`transport_from_scan`.
    """
    g = _dark_subtracted(images, dark)
    n = s_matrix_order(n_sources)
    if g.shape[0] != n:
        raise ValueError(f"{n_sources} sources need {n} multiplexed images, got {g.shape[0]}")
    if block_pixels < 1:
        raise ValueError(f"block_pixels must be >= 1, got {block_pixels}")
    if noise not in ("pixel", "global"):
        raise ValueError(f"noise must be 'pixel' or 'global', got {noise!r}")
    flat = g.reshape(n, -1)
    s = flat.shape[1]
    gain = 2.0 * np.sqrt(n) / (n + 1)  # frame noise -> entry noise
    given = None if noise_sigma is None else _frame_sigma(noise_sigma, g.shape[1:])
    if given is not None:
        sigma: float | np.ndarray = given * gain if given.ndim else float(given) * gain
    elif noise == "global":
        # Estimate on an evenly spread subset of camera pixels: the entries of a
        # sparse transport matrix are mostly zero, so their spread is the noise.
        step = max(1, s // 2048)
        sigma = _robust_sigma(demultiplex(flat[:, ::step], n_sources, ordering=ordering))
    else:
        sigma = np.empty(s, dtype=np.float32)
    parts = []
    for start in range(0, s, block_pixels):
        x = demultiplex(flat[:, start : start + block_pixels], n_sources, ordering=ordering)
        if given is None and noise == "pixel":
            assert isinstance(sigma, np.ndarray)
            sigma[start : start + x.shape[1]] = _entry_sigma(x, None, "pixel")
        thr = k * (sigma[start : start + x.shape[1]] if isinstance(sigma, np.ndarray)
                   and sigma.ndim else float(sigma))
        parts.append(_sparsify_columns(x, thr))
    transport = sp.vstack(parts, format="csr").astype(np.float32)
    return transport, sigma


def _dark_subtracted(images: np.ndarray, dark: np.ndarray | None) -> np.ndarray:
    """The image stack (n, H, W) as float32, checked, less the dark image if given."""
    g = np.asarray(images, dtype=np.float32)
    if g.ndim != 3 or g.shape[0] < 1:
        raise ValueError(f"images must have shape (n, H, W), got {g.shape}")
    if not np.all(np.isfinite(g)):
        raise ValueError("images contain NaN or infinite values")
    if dark is None:
        return g
    d = np.asarray(dark, dtype=np.float32)
    if d.shape != g.shape[1:]:
        raise ValueError(f"dark must have shape {g.shape[1:]}, got {d.shape}")
    return g - d


def _robust_sigma(values: np.ndarray) -> float:
    return float(mad_sigma(values, center=0.0))


def _frame_sigma(noise_sigma: float | np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """A given frame noise as a 0-d array or one value per camera pixel (H*W,)."""
    sig = np.asarray(noise_sigma, dtype=np.float32)
    if sig.ndim == 0:
        out = sig
    elif sig.shape == shape:
        out = sig.ravel()
    else:
        raise ValueError(f"noise_sigma must be a scalar or have shape {shape}, got {sig.shape}")
    if not np.all(np.isfinite(out)) or np.any(out < 0):
        raise ValueError("noise_sigma must be finite and non-negative")
    return out


def _entry_sigma(cols: np.ndarray, frame_sigma: float | None, noise: str) -> float | np.ndarray:
    """Entry noise of a (P, S) source-major block, estimated globally or per camera pixel."""
    if noise not in ("pixel", "global"):
        raise ValueError(f"noise must be 'pixel' or 'global', got {noise!r}")
    if frame_sigma is not None:
        return float(frame_sigma)
    if noise == "global":
        return _robust_sigma(cols)
    # Per camera pixel: the median absolute entry of its row (mostly zeros = noise).
    return mad_sigma(cols, center=0.0, axis=0).astype(np.float32)


def _sparsify_columns(cols: np.ndarray, threshold: float | np.ndarray) -> sp.csr_matrix:
    """(P, S) dense source-major block -> CSR (S, P) keeping entries >= threshold.

    ``threshold`` is a scalar or one value per camera pixel (S,).
    """
    thr = np.asarray(threshold, dtype=np.float32)
    src, pix = np.nonzero((cols >= (thr if thr.ndim == 0 else thr[None, :])) & (cols > 0))
    data = cols[src, pix].astype(np.float32)
    shape = (cols.shape[1], cols.shape[0])
    return sp.csr_matrix((data, (pix, src)), shape=shape)

"""Light transport matrix features: ScatterCount (Eq. 6.42), ScatterWidth (Eq. 6.43-6.45).

A row of the transport matrix ``T`` (camera pixels × display pixels) is the
correspondence vector ``c(m, n)`` of one camera pixel (Eq. 6.40/6.41). Through a
defect-free transparent part a telecentric camera pixel sees one or a few
neighbouring display pixels; a scattering defect spreads its line of sight over
many. ScatterCount counts the entries above a threshold ``t``; ScatterWidth is
the distance between the first and the last of them.

Design: ``T`` stays a ``scipy.sparse`` CSR matrix and both features are computed
in one vectorised pass over its stored entries (``O(nnz)``: a cumulative count
of the kept entries gives every row's count and, through ``reduceat`` over the
row segments, the first and last kept column). The thesis spent 17.9 s on a
100×100 × 500×500 matrix; the cost here is bounded by reading ``nnz`` entries
once (see ``docs/benchmarks.md``).

The threshold must come from the background noise level (6.4.1):
:func:`noise_threshold` turns the noise of one entry (returned by the
acquisition functions in :mod:`pipeline.multiplex`) into a threshold with a
chosen expected number of false entries per camera pixel.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import scipy.sparse as sp
from scipy.special import ndtri

__all__ = ["noise_threshold", "scatter_count", "scatter_features", "scatter_width"]

Width = Literal["index", "chebyshev"]


def noise_threshold(
    entry_sigma: float | np.ndarray, n_sources: int, *, false_per_pixel: float = 0.01
) -> float | np.ndarray:
    """Threshold ``t`` for the scatter features from the background noise level.

    Parameters
    ----------
    entry_sigma : float or ndarray of shape (S,)
        Standard deviation of the noise of one entry of ``T`` (one value, or one per
        camera pixel as returned by the acquisition functions with ``noise="pixel"``).
    n_sources : int
        Number of entries per correspondence vector (display pixels ``U · V``).
    false_per_pixel : float
        Expected number of pure-noise entries above ``t`` per camera pixel
        (Gaussian noise). ``0.01`` keeps ScatterCount of a clean pixel at its
        true value in 99 % of the pixels.

    Returns
    -------
    float or ndarray of float32, shape (S,)
        ``t = entry_sigma · Φ⁻¹(1 - false_per_pixel / n_sources)``.
    """
    sigma = np.asarray(entry_sigma, dtype=np.float64)
    if sigma.ndim > 1 or not np.all(np.isfinite(sigma)) or np.any(sigma < 0):
        raise ValueError("entry_sigma must be finite, >= 0, a scalar or one value per pixel")
    if n_sources < 1:
        raise ValueError(f"n_sources must be >= 1, got {n_sources}")
    if not 0 < false_per_pixel < n_sources:
        raise ValueError(
            f"false_per_pixel must lie in (0, n_sources={n_sources}), got {false_per_pixel}"
        )
    k = max(float(ndtri(1.0 - false_per_pixel / n_sources)), 0.0)
    if sigma.ndim == 0:
        return float(sigma) * k
    return (sigma * k).astype(np.float32)


def scatter_features(
    transport: sp.spmatrix,
    threshold: float | np.ndarray,
    *,
    image_shape: tuple[int, int] | None = None,
    emitter_shape: tuple[int, int] | None = None,
    width: Width = "index",
) -> tuple[np.ndarray, np.ndarray]:
    """ScatterCount and ScatterWidth of every camera pixel in one pass.

    Parameters
    ----------
    transport : scipy.sparse matrix, shape (S, P)
        Light transport matrix, rows = camera pixels ``m·N + n``, columns =
        display pixels ``v·U + u`` (row-major over the emitter).
    threshold : float or ndarray of shape (S,)
        ``t`` of Eq. 6.42-6.45 (entries ``>= t`` count), one value or one per
        camera pixel, e.g. from :func:`noise_threshold`. Must be positive.
    image_shape : (H, W), optional
        Reshape the results to the camera image (``H · W == S``).
    emitter_shape : (V, U), optional
        Display shape, needed for ``width="chebyshev"``.
    width : {"index", "chebyshev"}
        ``"index"``: Eq. 6.43-6.45 literally, ``E - A`` of the flat indices.
        ``"chebyshev"``: the largest distance in display pixels between two
        kept entries, ``max(u_max - u_min, v_max - v_min)`` (the exact diameter
        of the set in the Chebyshev metric; unlike the flat index it does not
        jump by ``U`` when the spread crosses a display row).

    Returns
    -------
    scatter_count : ndarray of float32, shape (S,) or (H, W)
    scatter_width : ndarray of float32, shape (S,) or (H, W)
        0 where no entry reaches ``t`` (Eq. 6.43).
    """
    t = _check_transport(transport, threshold, image_shape)
    if width not in ("index", "chebyshev"):
        raise ValueError(f"width must be 'index' or 'chebyshev', got {width!r}")
    if width == "chebyshev":
        if emitter_shape is None or len(emitter_shape) != 2:
            raise ValueError("width='chebyshev' needs emitter_shape=(V, U)")
        if emitter_shape[0] * emitter_shape[1] != t.shape[1]:
            raise ValueError(
                f"emitter_shape {tuple(emitter_shape)} does not match {t.shape[1]} columns"
            )
    thr = np.asarray(threshold, dtype=np.float32)
    keep = t.data >= (thr if thr.ndim == 0 else np.repeat(thr, np.diff(t.indptr)))
    cum = np.concatenate(([0], np.cumsum(keep, dtype=np.int64)))
    seg = cum[t.indptr]  # kept entries of row i: cols[seg[i]:seg[i+1]]
    count = np.diff(seg)
    cols = t.indices[keep].astype(np.int64)
    widths = np.zeros(t.shape[0], dtype=np.float32)
    rows = np.flatnonzero(count)
    if rows.size:
        starts = seg[rows]
        if width == "index":
            lo = np.minimum.reduceat(cols, starts)
            hi = np.maximum.reduceat(cols, starts)
            widths[rows] = hi - lo
        else:
            assert emitter_shape is not None  # checked above for chebyshev
            n_u = int(emitter_shape[1])
            u, v = cols % n_u, cols // n_u
            ru = np.maximum.reduceat(u, starts) - np.minimum.reduceat(u, starts)
            # v is monotone within a canonical CSR row, but min/max keeps us
            # independent of the column order.
            rv = np.maximum.reduceat(v, starts) - np.minimum.reduceat(v, starts)
            widths[rows] = np.maximum(ru, rv)
    sc = count.astype(np.float32)
    if image_shape is not None:
        return sc.reshape(image_shape), widths.reshape(image_shape)
    return sc, widths


def scatter_count(
    transport: sp.spmatrix,
    threshold: float | np.ndarray,
    *,
    image_shape: tuple[int, int] | None = None,
) -> np.ndarray:
    """ScatterCount ``sc(m, n) = |{i : c_i(m, n) >= t}|`` (Eq. 6.42): the first result of
    :func:`scatter_features`, with its arguments."""
    return scatter_features(transport, threshold, image_shape=image_shape)[0]


def scatter_width(
    transport: sp.spmatrix,
    threshold: float | np.ndarray,
    *,
    image_shape: tuple[int, int] | None = None,
    emitter_shape: tuple[int, int] | None = None,
    width: Width = "index",
) -> np.ndarray:
    """ScatterWidth ``sw(m, n) = E - A`` (Eq. 6.43-6.45), 0 where nothing reaches ``t``: the
    second result of :func:`scatter_features`, with its arguments."""
    return scatter_features(
        transport, threshold, image_shape=image_shape, emitter_shape=emitter_shape, width=width
    )[1]


def _check_transport(
    transport: sp.spmatrix, threshold: float | np.ndarray, image_shape: tuple[int, int] | None
) -> sp.csr_matrix:
    if not sp.issparse(transport):
        raise ValueError(
            f"transport must be a scipy.sparse matrix (S, P), got {type(transport).__name__}"
        )
    if transport.ndim != 2:
        raise ValueError(f"transport must be 2-D, got shape {transport.shape}")
    thr = np.asarray(threshold, dtype=np.float64)
    if thr.ndim > 1 or (thr.ndim == 1 and thr.shape != (transport.shape[0],)):
        raise ValueError(
            f"threshold must be a scalar or one value per row ({transport.shape[0]}), "
            f"got shape {thr.shape}"
        )
    if not np.all(np.isfinite(thr)) or np.any(thr <= 0):
        raise ValueError(
            "threshold must be positive (entries >= t count; t <= 0 would count every "
            f"stored zero), got min {float(thr.min()) if thr.size else thr}"
        )
    if image_shape is not None:
        if len(image_shape) != 2 or image_shape[0] * image_shape[1] != transport.shape[0]:
            raise ValueError(
                f"image_shape {tuple(image_shape)} does not match {transport.shape[0]} rows"
            )
    t = transport.tocsr()
    if not t.has_canonical_format:
        # Duplicate entries would be counted twice; sum them on a copy.
        t = t.copy()
        t.sum_duplicates()
    return t

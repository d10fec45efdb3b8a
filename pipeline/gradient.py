"""Deflection-map gradient (thesis Eq. 6.4) with the CMD, EMD or Euclidean distance.

For every interior scan position m = (m, n) the gradient compares the angular
histograms of the two vertical and the two horizontal neighbours,

    ||grad a(m)|| = 1/2 * sqrt(d{a(m+1,n), a(m-1,n)}^2 + d{a(m,n+1), a(m,n-1)}^2),

and the one-pixel border is 0.

Design: CMD is a quadratic form, CMD(f, h) = ||vec(f - h) @ W||^2 with
W W^T = sum_b B_b^T B_b fixed by the angular grid (``pipeline.distances.
cmd_factor``, factored once per (J, K) and cached). So the whole map is
transformed once, Y = A W, by BLAS in chunks of rows (one matrix product per
chunk, the chunk buffer bounded by the input's size), and a numba kernel fuses
the four neighbour differences and the norm per pixel. For 9 x 9 bins that replaces ~1600
LCD evaluations per pixel and pair with n multiply-adds per pixel, at BLAS
speed and exact to float rounding. For large angular grids the n x n product
outgrows the per-pair summed-area-table form, which is then used instead
(``_SAT_ABOVE_BINS``). The EMD and Euclidean distances run through the same
stencil, one numba ``prange`` over rows.

dtype policy: float64 input is transformed in float64; float32 and integer
input (e.g. uint16 counts) in float32. The result is always float32.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Literal

import numpy as np
from numba import njit, prange

from pipeline import _cmd_kernels, _emd_kernels
from pipeline.distances import cmd_factor

__all__ = ["deflection_gradient"]

Distance = Literal["cmd", "emd", "euclidean"]
CmdMethod = Literal["auto", "quadratic", "sat", "fastcmd"]

# Angular bins n = J*K above which the per-pair SAT form is used. The product
# costs n^2 multiply-adds per pixel at BLAS speed, the SAT form ~4 n^1.5 at
# scalar speed; measured on the 2-core development machine the product is
# still faster at 40 x 40 (67 vs 115 us per pixel) and they cross near 60 x 60,
# but W (n^2 floats) and its one-off factorisation (~1 s at 40 x 40) grow
# quadratically, so above 40 x 40 the memory-free SAT form is chosen.
_SAT_ABOVE_BINS = 1600
# Buffer per chunk of rows (never more than the input's size). Few, large
# chunks: every chunk is two parallel regions (BLAS, numba), and on a busy
# machine each region can wait a scheduler time slice for a descheduled
# thread; measured at 1210 x 1210 x 9 x 9 under load, 2 MiB chunks took 4-9 s,
# 32 MiB 0.24-0.9 s, 128 MiB 0.2-0.7 s. The two halo rows per chunk are
# recomputed, which is negligible at this size.
_CHUNK_BYTES = 128 << 20


@njit(cache=True, nogil=True, parallel=True)
def _finite_and_min(flat):  # pragma: no cover - compiled
    # One parallel pass instead of np.isfinite's full-size boolean temporary.
    n = flat.shape[0]
    nchunk = 64
    step = (n + nchunk - 1) // nchunk
    bad = np.zeros(nchunk, np.int64)
    mins = np.full(nchunk, np.inf)
    for c in prange(nchunk):
        lo = c * step
        hi = min(n, lo + step)
        cnt = 0
        mn = np.inf
        for i in range(lo, hi):
            v = flat[i]
            if not np.isfinite(v):
                cnt += 1
            elif v < mn:
                mn = v
        bad[c] = cnt
        mins[c] = mn
    return bad.sum(), mins.min()


def _check_map(a) -> np.ndarray:
    arr = np.asarray(a)
    if arr.dtype.kind not in "fiu":
        raise ValueError(
            f"deflection map a: dtype {arr.dtype} is not a real number type; "
            "pass float32, float64 or uint16 counts"
        )
    if arr.ndim != 4:
        raise ValueError(
            f"deflection map a: expected shape (M, N, J, K) with 4 dimensions, got {arr.shape}"
        )
    if min(arr.shape) < 1:
        raise ValueError(f"deflection map a: every axis needs length >= 1, got {arr.shape}")
    return np.ascontiguousarray(arr)


# Maps at least this large skip the up-front NaN scan where NaN/inf would
# reach the result anyway (see _needs_full_scan); smaller ones are scanned.
_SCAN_BYTES = 16 << 20


def _nan_error(arr: np.ndarray, bad: int) -> ValueError:
    return ValueError(
        f"deflection map a: contains {bad} NaN or infinite value(s) in shape "
        f"{arr.shape}; replace them (e.g. with 0 counts) before computing the gradient"
    )


def _scan_values(arr: np.ndarray) -> float:
    """Refuse NaN/inf; return the minimum value."""
    if arr.dtype.kind != "f":
        return float(arr.min()) if arr.dtype.kind == "i" else 0.0
    bad, mn = _finite_and_min(arr.reshape(-1))
    if bad:
        raise _nan_error(arr, bad)
    return float(mn)


def _needs_full_scan(arr: np.ndarray) -> bool:
    # With M, N >= 4 every position but the four corners feeds some interior
    # output, and the linear paths propagate NaN/inf into it; so a large map
    # is checked through its (small) result plus its corners, saving a full
    # pass over the input (~15 % of the CMD time at 1210 x 1210 x 9 x 9).
    M, N = arr.shape[:2]
    return arr.dtype.kind == "f" and (M < 4 or N < 4 or arr.nbytes <= _SCAN_BYTES)


def _check_result(arr: np.ndarray, out: np.ndarray) -> None:
    if arr.dtype.kind != "f":
        return
    corners = arr[[0, 0, -1, -1], [0, -1, 0, -1]]
    if np.isfinite(out).all() and np.isfinite(corners).all():
        return
    bad, _ = _finite_and_min(arr.reshape(-1))
    if bad:
        raise _nan_error(arr, bad)
    raise ValueError(
        f"deflection map a: values up to {float(np.abs(arr).max())!r} overflow the gradient "
        f"in {out.dtype}; scale the map down (e.g. to counts or fractions of the beam power)"
    )


@lru_cache(maxsize=32)
def _padded_factor(J: int, K: int, dtype: str) -> np.ndarray:
    """CMD factor W (n, n) with its columns zero-padded to a multiple of 16 (the kernel's
    SIMD blocks); read-only, cached per grid and dtype."""
    w = cmd_factor(J, K, np.dtype(dtype))
    n = w.shape[0]
    wp = np.zeros((n, -(-n // 16) * 16), dtype=w.dtype)
    wp[:, :n] = w
    wp.setflags(write=False)
    return wp


def _cmd_quadratic(arr: np.ndarray, out: np.ndarray) -> None:
    M, N, J, K = arr.shape
    n = J * K
    work = np.float64 if arr.dtype == np.float64 else np.float32
    wp = _padded_factor(J, K, np.dtype(work).str)
    # The kernel converts integer counts itself; other floats (e.g. float16) are
    # converted chunk by chunk. Buffers per chunk: y, plus that converted input
    # (halo rows included), within half the input's size and _CHUNK_BYTES, so that
    # with the (M, N) result the extra memory stays below the input's.
    x_dtype = work if arr.dtype.kind == "f" else arr.dtype
    row_bytes = N * n * np.dtype(work).itemsize * (2 if x_dtype != arr.dtype else 1)
    budget = min(_CHUNK_BYTES, arr.nbytes // 2)
    rows = int(max(1, min(M - 2, budget // row_bytes - 2)))
    y = np.empty((rows + 2, N, n), dtype=work)
    flat = arr.reshape(M, N, n)
    for r0 in range(1, M - 1, rows):
        r1 = min(M - 1, r0 + rows)  # output rows r0..r1-1 need input rows r0-1..r1
        span = r1 - r0 + 2
        x = np.ascontiguousarray(flat[r0 - 1 : r1 + 1], dtype=x_dtype).reshape(span * N, n)
        yv = y[:span]
        # y = x @ W by our own kernel, not BLAS: sgemm's result depends on its thread
        # count, and a verdict must not depend on the machine's cores. Overflow and
        # NaN are detected on the result (_check_result).
        _cmd_kernels.lower_transform_rows(x, wp, yv.reshape(span * N, n))
        _cmd_kernels.quadratic_gradient_rows(yv, out, r0)


def deflection_gradient(
    a,
    *,
    distance: Distance = "cmd",
    cmd_method: CmdMethod = "auto",
) -> np.ndarray:
    """Norm of the deflection-map gradient, Eq. 6.4 (with its 1/2), over a whole map.

    Parameters
    ----------
    a : array_like of shape (M, N, J, K)
        Deflection map: for every scan position (m, n) the intensity in angular
        bin (j, k). float32, float64 or integer counts (uint16); finite.
    distance : {"cmd", "emd", "euclidean"}, optional
        The distance d of Eq. 6.4: the Generalized Cramér-von Mises Distance
        (Eq. 6.13, default), the Earth Mover's Distance with L1 ground distance
        on normalised histograms (Eq. 6.6-6.8; a pair where one histogram holds
        no light contributes 0), or the Euclidean distance (Eq. 6.20).
    cmd_method : {"auto", "quadratic", "sat", "fastcmd"}, optional
        How CMD is computed; all give the same numbers up to float rounding.
        "auto" picks the quadratic form up to 1600 bins (40 x 40) and the
        per-pair SAT form above; "fastcmd" is the thesis's Alg. 6.1 per pair (a slow baseline).

    Returns
    -------
    ndarray of shape (M, N), float32
        Gradient norm; 0 on the one-pixel border.

    Raises
    ------
    ValueError
        Wrong number of dimensions, non-real dtype, NaN/inf values, values so
        large the result overflows, negative intensities for the EMD, or an
        unknown ``distance``/``cmd_method``.

    Notes
    -----
    Large CMD/Euclidean maps are not scanned for NaN up front: NaN/inf
    propagate into every output that uses them, so the (M, N) result and the
    four corner histograms (which no output uses) are checked instead, and a
    full scan runs only to word the error. This saves a pass over the input.

    Examples
    --------
    >>> import numpy as np
    >>> a = np.zeros((3, 3, 9, 9), np.float32)
    >>> a[:, :, 4, 4] = 1
    >>> a[2, 1] = 0; a[2, 1, 4, 5] = 1      # the beam below the centre is deflected
    >>> float(deflection_gradient(a)[1, 1])  # 1/2 * CMD(delta(4,5), delta(4,4)) = 41/2
    20.5
    """
    if distance not in ("cmd", "emd", "euclidean"):
        raise ValueError(f"distance must be 'cmd', 'emd' or 'euclidean', got {distance!r}")
    if cmd_method not in ("auto", "quadratic", "sat", "fastcmd"):
        raise ValueError(
            f"cmd_method must be 'auto', 'quadratic', 'sat' or 'fastcmd', got {cmd_method!r}"
        )
    arr = _check_map(a)
    full_scan = distance == "emd" or _needs_full_scan(arr)
    minimum = _scan_values(arr) if full_scan else 0.0
    M, N, J, K = arr.shape
    out = np.zeros((M, N), dtype=np.float32)
    if M < 3 or N < 3:
        return out  # every position is border
    if distance == "euclidean":
        _emd_kernels.euclidean_gradient(arr, out)
    elif distance == "emd":
        if minimum < 0:
            raise ValueError(
                f"deflection map a: has negative intensities (min {minimum!r}); the EMD "
                "compares normalised histograms of non-negative intensities"
            )
        _emd_kernels.emd_gradient(arr, out)
        if not np.isfinite(out).all():
            raise RuntimeError(
                "EMD solver exceeded its iteration bounds (an internal invariant failed) on "
                f"{int(np.count_nonzero(~np.isfinite(out)))} position(s); please report"
            )
    else:
        method = cmd_method
        if method == "auto":
            method = "quadratic" if J * K <= _SAT_ABOVE_BINS else "sat"
        if method == "quadratic":
            _cmd_quadratic(arr, out)
        elif method == "sat":
            _cmd_kernels.sat_gradient(arr, out)
        else:
            _cmd_kernels.fastcmd_gradient(arr, out)
    if not full_scan:
        _check_result(arr, out)
    return out

"""Distances between two angular intensity distributions (thesis Sec. 6.1.1-6.1.2).

The deflection-map gradient (Eq. 6.4) compares the angular histograms of
neighbouring scan positions with a distance ``d``. This module gives the three
the thesis evaluates, each exact:

- ``cmd``: the discrete Generalized Cramér-von Mises Distance, Eq. 6.13 with
  square kernels and b = 0..max(J, K) (Alg. 6.1); inputs are *not* normalised,
  so it sees intensity differences (criterion 3). Computed with one summed
  area table of the difference f - h and row-band prefix sums (O(n^1.5) with a
  small constant). ``cmd_reference`` (naive Eq. 6.13, O(n^2.5)) and
  ``fastcmd`` (Alg. 6.1/6.2 as printed) are kept as references.
- ``emd``: Earth Mover's Distance with L1 ground distance in bins on normalised
  histograms (Eq. 6.6-6.8), solved exactly as a min-cost flow on the
  4-neighbour grid graph by a network simplex (see ``pipeline._emd_kernels``).
- ``euclidean``: Eq. 6.20.

``cmd_factor(J, K)`` exposes the quadratic form behind the fast map gradient:
CMD(f, h) = ||vec(f - h) @ W||^2 with W W^T = sum_b B_b^T B_b.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from pipeline import _cmd_kernels, _emd_kernels
from pipeline._validate import check_histogram_pair

__all__ = ["cmd", "cmd_factor", "cmd_reference", "emd", "euclidean", "fastcmd"]


def cmd(f, h) -> float:
    """Generalized Cramér-von Mises Distance of two angular histograms (Eq. 6.13).

    Parameters
    ----------
    f, h : array_like of shape (J, K)
        Non-normalised intensity histograms (any real dtype, finite).

    Returns
    -------
    float
        sum over positions x and b = 0..max(J, K) of (F(x, b) - H(x, b))^2,
        where F, H are the localized cumulative distributions (box sums of
        half-width b clipped to the grid, Eq. 6.11).

    Notes
    -----
    LCDs are linear, so only the summed area table of d = f - h is built; for a
    fixed row j and b the clipped row band is shared by all columns, which
    turns every LCD into one difference of band prefix sums. Once a box covers
    the whole grid the remaining b contribute (sum d)^2 each, in closed form.

    Examples
    --------
    >>> import numpy as np
    >>> f = np.zeros((9, 9)); f[4, 4] = 1
    >>> h = np.zeros((9, 9)); h[4, 5] = 1
    >>> cmd(f, h)
    41.0
    """
    return _on_pair(_cmd_kernels.sat_cmd, f, h)


def cmd_reference(f, h) -> float:
    """Naive Eq. 6.13: every LCD summed box by box, O(n^2.5). For tests and benchmarks.

    Takes ``f, h`` as :func:`cmd` does and returns its value up to float rounding.
    """
    return _on_pair(_cmd_kernels.naive_cmd, f, h)


def fastcmd(f, h) -> float:
    """Algorithm 6.1/6.2 (fastCMD) as printed in the thesis: two SATs, fastLCD per (x, b).

    Takes ``f, h`` as :func:`cmd` does and returns its value up to float rounding.
    """
    return _on_pair(_cmd_kernels.fastcmd, f, h)


def _on_pair(kernel, f, h) -> float:
    """``kernel(f, h)`` as a float, on a checked float64 pair."""
    f, h = check_histogram_pair(f, h)
    return float(kernel(f, h))


def emd(f, h) -> float:
    """Earth Mover's Distance with L1 ground distance in bins (Eq. 6.6-6.8).

    Parameters
    ----------
    f, h : array_like of shape (J, K)
        Non-negative histograms with positive sums; each is normalised to sum 1
        (Eq. 6.8), so the result does not depend on their total intensities.

    Returns
    -------
    float
        Minimum total (mass x Manhattan distance in bins) to turn f into h.

    Notes
    -----
    Exact: the L1 cost between grid bins is the shortest-path length in the
    4-neighbour grid graph with unit edges, so the transport optimum equals a
    min-cost flow on ~2n edges, solved by a network simplex on spanning trees
    of the grid with integer potentials (a closed-form dual for 3 x 3 grids).
    Agrees with ``ot.emd2`` on the dense L1 cost matrix.

    Examples
    --------
    >>> import numpy as np
    >>> f = np.zeros((9, 9)); f[3, 3] = 1
    >>> h = np.zeros((9, 9)); h[4, 5] = 1
    >>> emd(f, h)
    3.0
    """
    f, h = _histogram_pair_fast(f, h)
    value, status = _emd_kernels.emd_pair(f, h)
    if status == _emd_kernels.STATUS_OK:
        if np.isnan(value):
            raise RuntimeError(
                "EMD solver exceeded its iteration bounds (an internal invariant failed); "
                f"please report with the two histograms (shape {f.shape})"
            )
        return float(value)
    if status == _emd_kernels.STATUS_NOT_FINITE:
        raise ValueError("f or h: contains NaN or infinite values; replace or mask them")
    if status == _emd_kernels.STATUS_NEGATIVE:
        raise ValueError(
            f"f or h: has negative entries (min {min(f.min(), h.min())!r}); intensities are >= 0"
        )
    name, x = ("f", f) if status == _emd_kernels.STATUS_EMPTY_F else ("h", h)
    raise ValueError(
        f"{name}: sums to {x.sum()!r}; the EMD needs a histogram with light in it "
        "(Eq. 6.8 normalises by the sum)"
    )


def euclidean(f, h) -> float:
    """Euclidean distance of two histograms (Eq. 6.20), on raw intensities.

    Parameters
    ----------
    f, h : array_like of shape (J, K)

    Returns
    -------
    float
        sqrt(sum_j (f_j - h_j)^2).
    """
    f, h = check_histogram_pair(f, h)
    return float(np.sqrt(np.sum((f - h) ** 2)))


def _histogram_pair_fast(f, h) -> tuple[np.ndarray, np.ndarray]:
    # Shape and dtype checks only; values (NaN, sign, sum) are checked inside
    # the kernel, which makes a 9 x 9 EMD call a few microseconds cheaper.
    f = np.asarray(f)
    h = np.asarray(h)
    for name, x in (("f", f), ("h", h)):
        if x.dtype.kind not in "fiu":
            raise ValueError(
                f"{name}: dtype {x.dtype} is not a real number type; "
                "pass float32, float64 or an unsigned/signed integer array"
            )
        if x.ndim != 2:
            raise ValueError(f"{name}: expected 2 dimensions, got shape {x.shape}")
        if min(x.shape) < 1:
            raise ValueError(f"{name}: every axis needs length at least 1, got shape {x.shape}")
    if f.shape != h.shape:
        raise ValueError(f"f and h must have the same shape (J, K), got {f.shape} and {h.shape}")
    return np.ascontiguousarray(f, dtype=np.float64), np.ascontiguousarray(h, dtype=np.float64)


def _band(size: int, b: int) -> np.ndarray:
    idx = np.arange(size)
    return (np.abs(idx[:, None] - idx[None, :]) <= b).astype(np.float64)


@lru_cache(maxsize=32)
def _cmd_factor_cached(J: int, K: int) -> np.ndarray:
    # K = sum_b B_b^T B_b with B_b = A_b (x) C_b the clipped box-sum operator of
    # half-width b (row-major vec, so kron(rows, columns)). B_0 = I makes it
    # positive definite, so Cholesky exists and is well conditioned.
    gram = np.zeros((J * K, J * K))
    for b in range(max(J, K) + 1):
        a = _band(J, b)
        c = _band(K, b)
        gram += np.kron(a.T @ a, c.T @ c)
    w = np.linalg.cholesky(gram)
    w.setflags(write=False)
    return w


def cmd_factor(J: int, K: int, dtype=np.float64) -> np.ndarray:
    """Factor W of the CMD quadratic form on a (J, K) grid, cached per (J, K).

    Parameters
    ----------
    J, K : int
        Angular grid shape.
    dtype : numpy dtype, optional
        float64 (default) or float32.

    Returns
    -------
    ndarray of shape (J*K, J*K), read-only
        Lower-triangular W with W W^T = sum_b B_b^T B_b, so that
        ``cmd(f, h) == np.sum(((f - h).ravel() @ W) ** 2)``.
    """
    if int(J) != J or int(K) != K or J < 1 or K < 1:
        raise ValueError(f"cmd_factor: J and K must be positive integers, got {J!r}, {K!r}")
    dt = np.dtype(dtype)
    if dt not in (np.float64, np.float32):
        raise ValueError(f"cmd_factor: dtype must be float64 or float32, got {dt}")
    return _cmd_factor_as(int(J), int(K), dt.str)


@lru_cache(maxsize=32)
def _cmd_factor_as(J: int, K: int, dtype: str) -> np.ndarray:
    w = _cmd_factor_cached(J, K)
    if np.dtype(dtype) == w.dtype:
        return w
    out = w.astype(dtype)
    out.setflags(write=False)
    return out

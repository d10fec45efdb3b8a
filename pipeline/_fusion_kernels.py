"""Compiled kernels of the channel fusion (private; see ``pipeline.fusion``).

The fusion of Eq. 6.34 / 6.39 is a per-pixel weighted mean over C channels.
The weights depend only on what was taught, so they are normalised once at
teach time; inspecting a part is then one pass over the C-channel image and
the weights: ``out[m, n] = sum_c g[c, m, n] * w[c, m, n]``. Rows run in
parallel; the inner loop walks one row of one channel at a time, so both
arrays are read contiguously (channel-first layout) and the loop vectorises.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, nogil=True, parallel=True, fastmath=True)
def weighted_sum(g, w, scale, out):  # pragma: no cover - compiled
    """out[m, n] = scale * sum_c g[c, m, n] * w[c, m, n].

    ``g`` any real dtype; ``w`` float32 (scale 1) or uint16 fixed point
    (scale 1/65535: a third less memory traffic, the kernel's only cost).
    """
    c_count, rows, cols = g.shape
    for m in prange(rows):
        acc = np.zeros(cols, dtype=np.float32)
        for c in range(c_count):
            for n in range(cols):
                acc[n] += np.float32(g[c, m, n]) * np.float32(w[c, m, n])
        for n in range(cols):
            out[m, n] = acc[n] * scale
    return out


@njit(cache=True, nogil=True, parallel=True)
def normalise_weights(w, out, total):  # pragma: no cover - compiled
    """out = w / sum_c w (0 where the sum is 0); ``total`` receives the sum (M, N)."""
    c_count, rows, cols = w.shape
    for m in prange(rows):
        for n in range(cols):
            s = 0.0
            for c in range(c_count):
                s += w[c, m, n]
            total[m, n] = s
            if s > 0.0:
                inv = 1.0 / s
                for c in range(c_count):
                    out[c, m, n] = w[c, m, n] * inv
            else:
                for c in range(c_count):
                    out[c, m, n] = 0.0
    return out


@njit(cache=True, nogil=True, parallel=True)
def trimmed_mean(stack, center, limit, out, kept):  # pragma: no cover - compiled
    """Mean over axis 0 of ``stack`` (N, C, M, K) of the samples within ``limit`` of ``center``.

    ``limit`` (C, M, K) is the per-pixel rejection half-width; where every
    sample is rejected (cannot happen when ``center`` is the median and
    ``limit`` >= 0, but stays safe) the centre itself is the estimate.
    ``kept`` (C, M, K) receives how many samples were used.
    """
    n_parts, c_count, rows, cols = stack.shape
    for m in prange(rows):
        for c in range(c_count):
            for n in range(cols):
                s = 0.0
                k = 0
                mid = center[c, m, n]
                lim = limit[c, m, n]
                for i in range(n_parts):
                    x = stack[i, c, m, n]
                    if abs(x - mid) <= lim:
                        s += x
                        k += 1
                out[c, m, n] = s / k if k > 0 else mid
                kept[c, m, n] = k
    return out

"""Numba kernels for the Generalized Cramér-von Mises Distance (thesis Sec. 6.1.2).

Three per-pair kernels compute the same number, Eq. 6.13 with square kernels
and b = 0..max(J, K):

- ``naive_cmd``: the direct double sum, every LCD summed box by box, O(n^2.5).
  The reference whose correctness is evident from the equation.
- ``fastcmd``: Algorithm 6.1/6.2 as printed: one summed area table (SAT) per
  histogram, fastLCD with clipping per (position, b), O(n^1.5).
- ``sat_cmd``: ours, still O(n^1.5) but with a fraction of the work. The LCD is
  linear, so only the SAT of the difference d = f - h is needed; for a fixed
  row and b the clipped row band is the same for every column, so the band's
  column-prefix sums T are formed once and each LCD is one subtraction
  T[c1] - T[c0] in a branch-light inner loop the compiler vectorises.

Map kernels apply a per-pair form to the Eq. 6.4 neighbour pairs (prange over
rows), and ``quadratic_gradient_rows`` is the fused neighbour-difference step of
the quadratic form CMD(f, h) = ||W^T (f - h)||^2 (see ``pipeline.gradient``).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

# Let LLVM reorder float sums so reductions vectorise (no "nnan"/"ninf":
# NaN and inf must still propagate, callers detect them on the result).
# Every kernel here, references included, is compiled with the same flags so
# benchmarks compare algorithms, not compiler settings.
_FM = {"reassoc", "contract"}


@njit(cache=True, nogil=True, fastmath=_FM)
def naive_cmd(f, h):  # pragma: no cover - compiled
    J, K = f.shape
    bmax = max(J, K)
    acc = 0.0
    for j in range(J):
        for k in range(K):
            for b in range(bmax + 1):
                r0 = max(0, j - b)
                r1 = min(J - 1, j + b)
                c0 = max(0, k - b)
                c1 = min(K - 1, k + b)
                sf = 0.0
                sh = 0.0
                for r in range(r0, r1 + 1):
                    for c in range(c0, c1 + 1):
                        sf += f[r, c]
                        sh += h[r, c]
                diff = sf - sh
                acc += diff * diff
    return acc


@njit(cache=True, nogil=True, fastmath=_FM)
def _summed_area_table(i):  # pragma: no cover - compiled
    # Eq. 6.17 on a zero-padded table: s[m, n] = sum of i[:m, :n], so the
    # "m_f - 1" index of Alg. 6.2 never leaves the array.
    M, N = i.shape
    s = np.zeros((M + 1, N + 1))
    for m in range(1, M + 1):
        for n in range(1, N + 1):
            s[m, n] = i[m - 1, n - 1] + s[m - 1, n] + s[m, n - 1] - s[m - 1, n - 1]
    return s


@njit(cache=True, nogil=True, inline="always", fastmath=_FM)
def _fast_lcd(s, m, n, b, M, N):  # pragma: no cover - compiled
    # Algorithm 6.2 with 1-based positions m in 1..M: clip the box to the domain
    # and read four SAT entries (Eq. 6.18).
    mf = max(1, m - b)
    mt = min(M, m + b)
    nf = max(1, n - b)
    nt = min(N, n + b)
    return s[mt, nt] - s[mf - 1, nt] - s[mt, nf - 1] + s[mf - 1, nf - 1]


@njit(cache=True, nogil=True, fastmath=_FM)
def fastcmd(f, h):  # pragma: no cover - compiled
    # Algorithm 6.1 as printed: two SATs, three nested loops, two fastLCDs.
    M, N = f.shape
    sf = _summed_area_table(f)
    sh = _summed_area_table(h)
    bmax = max(M, N)
    acc = 0.0
    for m in range(1, M + 1):
        for n in range(1, N + 1):
            for b in range(bmax + 1):
                diff = _fast_lcd(sf, m, n, b, M, N) - _fast_lcd(sh, m, n, b, M, N)
                acc += diff * diff
    return acc


@njit(cache=True, nogil=True, fastmath=_FM)
def _sat_cmd_work(d, s, t):  # pragma: no cover - compiled
    # d: difference histogram (J, K); s: (J + 1, K + 1) and t: (K + 1,) scratch.
    J, K = d.shape
    bmax = max(J, K)
    for c in range(K + 1):
        s[0, c] = 0.0
    for r in range(J):
        s[r + 1, 0] = 0.0
        run = 0.0
        for c in range(K):
            run += d[r, c]
            s[r + 1, c + 1] = s[r, c + 1] + run
    total = s[J, K]
    acc = 0.0
    for j in range(J):
        for b in range(bmax + 1):
            r0 = max(0, j - b)
            r1 = min(J, j + b + 1)
            if r0 == 0 and r1 == J and b >= K - 1:
                # Box covers the whole domain for this and every larger b:
                # each of the K positions of row j sees the total.
                acc += (bmax + 1 - b) * K * total * total
                break
            for c in range(K + 1):
                t[c] = s[r1, c] - s[r0, c]
            for k in range(K):
                c0 = k - b
                if c0 < 0:
                    c0 = 0
                c1 = k + b + 1
                if c1 > K:
                    c1 = K
                lcd = t[c1] - t[c0]
                acc += lcd * lcd
    return acc


@njit(cache=True, nogil=True, fastmath=_FM)
def sat_cmd(f, h):  # pragma: no cover - compiled
    J, K = f.shape
    d = np.empty((J, K))
    for j in range(J):
        for k in range(K):
            d[j, k] = np.float64(f[j, k]) - np.float64(h[j, k])
    return _sat_cmd_work(d, np.empty((J + 1, K + 1)), np.empty(K + 1))


@njit(cache=True, nogil=True, parallel=True, fastmath=_FM)
def sat_gradient(a, out):  # pragma: no cover - compiled
    # Eq. 6.4 with the per-pair SAT form: for angular grids too large for the
    # n x n quadratic form. a: (M, N, J, K) any real dtype; out (M, N) float32.
    M, N, J, K = a.shape
    for m in prange(1, M - 1):
        d = np.empty((J, K))
        s = np.empty((J + 1, K + 1))
        t = np.empty(K + 1)
        for n in range(1, N - 1):
            for j in range(J):
                for k in range(K):
                    d[j, k] = np.float64(a[m + 1, n, j, k]) - np.float64(a[m - 1, n, j, k])
            dm = _sat_cmd_work(d, s, t)
            for j in range(J):
                for k in range(K):
                    d[j, k] = np.float64(a[m, n + 1, j, k]) - np.float64(a[m, n - 1, j, k])
            dn = _sat_cmd_work(d, s, t)
            out[m, n] = 0.5 * np.sqrt(dm * dm + dn * dn)


@njit(cache=True, nogil=True, parallel=True, fastmath=_FM)
def fastcmd_gradient(a, out):  # pragma: no cover - compiled
    # The thesis's way of computing a whole map: Alg. 6.1 per neighbour pair,
    # parallel over rows. Kept as the benchmark's baseline.
    M, N, J, K = a.shape
    for m in prange(1, M - 1):
        f = np.empty((J, K))
        h = np.empty((J, K))
        for n in range(1, N - 1):
            for j in range(J):
                for k in range(K):
                    f[j, k] = a[m + 1, n, j, k]
                    h[j, k] = a[m - 1, n, j, k]
            dm = fastcmd(f, h)
            for j in range(J):
                for k in range(K):
                    f[j, k] = a[m, n + 1, j, k]
                    h[j, k] = a[m, n - 1, j, k]
            dn = fastcmd(f, h)
            out[m, n] = 0.5 * np.sqrt(dm * dm + dn * dn)


@njit(cache=True, nogil=True, parallel=True, fastmath=_FM)
def lower_transform_rows(x, wp, y):  # pragma: no cover - compiled
    # y[r] = x[r] @ W for a lower-triangular W (n, n): y[j] = sum_{i >= j} x[i] W[i, j].
    # wp is W with its columns zero-padded to a multiple of 16, so the triangle's
    # inner loop runs whole SIMD blocks; four rows share each load of wp. Every y
    # element is summed in the same order (i ascending) whatever the thread count
    # (BLAS's sgemm splits rows by its thread count and changes the last bits of y).
    # x may be integer counts: they are converted here, to y's dtype.
    R, n = x.shape
    P = wp.shape[1]
    G = 64  # rows per parallel task (16 groups of four): buffers once per task
    for t in prange((R + G - 1) // G):
        acc = np.empty((4, P), y.dtype)
        xr = np.zeros((4, n), y.dtype)
        for r0 in range(t * G, min(R, t * G + G), 4):
            nr = min(4, R - r0)
            acc[:] = 0
            for q in range(nr):
                for i in range(n):
                    xr[q, i] = x[r0 + q, i]
            for i in range(n):
                x0 = xr[0, i]
                x1 = xr[1, i]
                x2 = xr[2, i]
                x3 = xr[3, i]
                top = min(P, ((i + 16) // 16) * 16)
                for j in range(top):
                    wv = wp[i, j]
                    acc[0, j] += x0 * wv
                    acc[1, j] += x1 * wv
                    acc[2, j] += x2 * wv
                    acc[3, j] += x3 * wv
            for q in range(nr):
                for j in range(n):
                    y[r0 + q, j] = acc[q, j]


@njit(cache=True, nogil=True, parallel=True, fastmath=_FM)
def quadratic_gradient_rows(y, out, row0):  # pragma: no cover - compiled
    # y: (R + 2, N, n) transformed rows y = vec(a) @ W for map rows
    # row0 - 1 .. row0 + R; writes out[row0 + i, 1:N-1] for i in 0..R-1.
    # CMD of a neighbour pair is the squared distance of their y vectors.
    # Sums run in y's dtype (float32 for float32/uint16 maps: twice the SIMD
    # width, error ~1e-6 relative), the final norm in float64.
    R2, N, n = y.shape
    zero = np.zeros(1, y.dtype)[0]
    for i in prange(R2 - 2):
        for c in range(1, N - 1):
            dm = zero
            dn = zero
            for q in range(n):
                u = y[i + 2, c, q] - y[i, c, q]
                v = y[i + 1, c + 1, q] - y[i + 1, c - 1, q]
                dm += u * u
                dn += v * v
            dm64 = np.float64(dm)
            dn64 = np.float64(dn)
            out[row0 + i, c] = 0.5 * np.sqrt(dm64 * dm64 + dn64 * dn64)

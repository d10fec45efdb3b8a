"""Numba kernels for the Earth Mover's Distance with L1 ground distance on a grid.

Design: with the L1 (Manhattan) ground distance in bins, the cost of moving
mass between two bins equals the length of a shortest path in the 4-neighbour
grid graph with unit edge costs. The dense n x n transportation problem
(Eq. 6.6-6.7) therefore has the same optimum as an uncapacitated min-cost flow
on the grid's ~2n edges (the observation behind Ling & Okada's EMD-L1, which
is the Tree-EMD the thesis used). We solve that flow exactly with successive
shortest paths in primal-dual form:

- node potentials keep every residual reduced cost >= 0 (costs are +-1 and the
  potentials integers, so reduced costs are exact integers);
- one Dijkstra per phase raises the potentials up to the nearest deficit;
- within a phase, depth-first augmentations along zero-reduced-cost arcs move
  as much mass as the admissible graph carries; nodes from which a search
  failed stay dead for the rest of the phase.

The number of phases is bounded by the grid's diameter (J + K), and each phase
costs O(n^2) at most, so a 9 x 9 pair takes microseconds.

Flow is stored per node and direction (right, left, down, up); at most one of
an edge's two directions carries flow, the other direction's residual arc is
then the cancelling arc of cost -1.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

_INF = 1 << 30
# Mass below this (on histograms normalised to 1) is float rounding, not supply.
_EPS = 1e-14


@njit(cache=True, nogil=True, inline="always")
def _neighbour(u, d, J, K):  # pragma: no cover - compiled
    j = u // K
    k = u - j * K
    if d == 0:
        return u + 1 if k + 1 < K else -1
    if d == 1:
        return u - 1 if k > 0 else -1
    if d == 2:
        return u + K if j + 1 < J else -1
    return u - K if j > 0 else -1


@njit(cache=True, nogil=True)
def emd_l1_work(excess, J, K, ws):  # pragma: no cover - compiled
    """Min-cost flow for supplies ``excess`` (n,), summing to ~0; returns the cost.

    ``excess`` is consumed; ``ws`` is the scratch tuple from ``alloc_workspace``.
    """
    flow, pi, dist, done, dead, vis, it, pnode, pdir, head, pool_node, pool_next = ws
    n = J * K
    for u in range(n):
        pi[u] = 0
        vis[u] = 0
        for d in range(4):
            flow[u, d] = 0.0
    stamp = 0
    while True:
        # --- Dijkstra from every remaining source, stop at the first deficit
        # node. Reduced costs are small non-negative integers, so a circular
        # bucket queue (Dial) of C + 1 buckets replaces the heap: O(arcs + C).
        cmax = 0
        for u in range(n):
            done[u] = False
            dead[u] = False
            dist[u] = _INF
            for d in range(4):
                v = _neighbour(u, d, J, K)
                if v >= 0:
                    rc = (-1 if flow[v, d ^ 1] > 0.0 else 1) + pi[u] - pi[v]
                    if rc > cmax:
                        cmax = rc
        nb = cmax + 1
        if nb > head.shape[0]:
            head = np.empty(nb, np.int64)
        for b in range(nb):
            head[b] = -1
        npool = 0
        queued = 0
        for u in range(n):
            if excess[u] > _EPS:
                dist[u] = 0
                pool_node[npool] = u
                pool_next[npool] = head[0]
                head[0] = npool
                npool += 1
                queued += 1
        if queued == 0:
            break
        reach = _INF
        cur = 0
        while queued > 0:
            slot = cur % nb
            e = head[slot]
            if e < 0:
                cur += 1
                continue
            head[slot] = pool_next[e]
            queued -= 1
            u = pool_node[e]
            if done[u] or dist[u] != cur:
                continue  # stale entry
            done[u] = True
            if excess[u] < -_EPS:
                reach = cur
                break
            for d in range(4):
                v = _neighbour(u, d, J, K)
                if v < 0 or done[v]:
                    continue
                cost = -1 if flow[v, d ^ 1] > 0.0 else 1
                nd = cur + cost + pi[u] - pi[v]
                if nd < dist[v]:
                    dist[v] = nd
                    b = nd % nb
                    pool_node[npool] = v
                    pool_next[npool] = head[b]
                    head[b] = npool
                    npool += 1
                    queued += 1
        if reach == _INF:
            break  # unbalanced input: nothing more can be routed
        for u in range(n):
            pi[u] += dist[u] if dist[u] < reach else reach
        # --- augment along admissible (zero reduced cost) arcs.
        for s in range(n):
            while excess[s] > _EPS and not dead[s]:
                stamp += 1
                depth = 0
                pnode[0] = s
                vis[s] = stamp
                it[s] = 0
                found = False
                while depth >= 0:
                    u = pnode[depth]
                    if depth > 0 and excess[u] < -_EPS:
                        found = True
                        break
                    advanced = False
                    while it[u] < 4:
                        d = it[u]
                        it[u] += 1
                        v = _neighbour(u, d, J, K)
                        if v < 0 or vis[v] == stamp or dead[v]:
                            continue
                        cost = -1 if flow[v, d ^ 1] > 0.0 else 1
                        if cost + pi[u] - pi[v] != 0:
                            continue
                        vis[v] = stamp
                        it[v] = 0
                        pdir[depth] = d
                        depth += 1
                        pnode[depth] = v
                        advanced = True
                        break
                    if not advanced:
                        depth -= 1
                if not found:
                    # Everything this search reached cannot reach a deficit now.
                    for v in range(n):
                        if vis[v] == stamp:
                            dead[v] = True
                    break
                t = pnode[depth]
                delta = min(excess[s], -excess[t])
                for i in range(depth):
                    u = pnode[i]
                    v = pnode[i + 1]
                    back = flow[v, pdir[i] ^ 1]
                    if back > 0.0 and back < delta:
                        delta = back
                for i in range(depth):
                    u = pnode[i]
                    v = pnode[i + 1]
                    d = pdir[i]
                    back = flow[v, d ^ 1]
                    if back > 0.0:
                        # The cancelling arc: undo flow instead of adding new flow.
                        rest = back - delta
                        flow[v, d ^ 1] = rest if rest > _EPS * 1e-3 else 0.0
                    else:
                        flow[u, d] += delta
                excess[s] -= delta
                excess[t] += delta
    cost = 0.0
    for u in range(n):
        for d in range(4):
            cost += flow[u, d]
    return cost


@njit(cache=True, nogil=True)
def alloc_workspace(n):  # pragma: no cover - compiled
    return (
        np.empty((n, 4)),
        np.empty(n, np.int64),
        np.empty(n, np.int64),
        np.empty(n, np.bool_),
        np.empty(n, np.bool_),
        np.empty(n, np.int64),
        np.empty(n, np.int64),
        np.empty(n + 1, np.int64),
        np.empty(n + 1, np.int64),
        np.empty(2 * n + 8, np.int64),
        np.empty(5 * n + 1, np.int64),
        np.empty(5 * n + 1, np.int64),
    )


@njit(cache=True, nogil=True)
def emd_pair(f, h):  # pragma: no cover - compiled
    # f, h: (J, K) non-negative with positive sums; normalised here (Eq. 6.8).
    J, K = f.shape
    n = J * K
    sf = 0.0
    sh = 0.0
    for j in range(J):
        for k in range(K):
            sf += f[j, k]
            sh += h[j, k]
    excess = np.empty(n)
    for j in range(J):
        for k in range(K):
            excess[j * K + k] = f[j, k] / sf - h[j, k] / sh
    return emd_l1_work(excess, J, K, alloc_workspace(n))


@njit(cache=True, nogil=True, inline="always")
def _load_pair(a, m1, n1, m2, n2, excess, J, K):  # pragma: no cover - compiled
    s1 = 0.0
    s2 = 0.0
    for j in range(J):
        for k in range(K):
            s1 += np.float64(a[m1, n1, j, k])
            s2 += np.float64(a[m2, n2, j, k])
    if s1 <= 0.0 or s2 <= 0.0:
        return False
    for j in range(J):
        for k in range(K):
            excess[j * K + k] = np.float64(a[m1, n1, j, k]) / s1 - np.float64(a[m2, n2, j, k]) / s2
    return True


@njit(cache=True, nogil=True, parallel=True)
def emd_gradient(a, out):  # pragma: no cover - compiled
    # Eq. 6.4 with the EMD; a pair where one side carries no light has no
    # normalised histogram (Eq. 6.8) and contributes 0.
    M, N, J, K = a.shape
    n = J * K
    for m in prange(1, M - 1):
        ws = alloc_workspace(n)
        excess = np.empty(n)
        for c in range(1, N - 1):
            dm = 0.0
            dn = 0.0
            if _load_pair(a, m + 1, c, m - 1, c, excess, J, K):
                dm = emd_l1_work(excess, J, K, ws)
            if _load_pair(a, m, c + 1, m, c - 1, excess, J, K):
                dn = emd_l1_work(excess, J, K, ws)
            out[m, c] = 0.5 * np.sqrt(dm * dm + dn * dn)


@njit(cache=True, nogil=True, parallel=True)
def euclidean_gradient(a, out):  # pragma: no cover - compiled
    # Eq. 6.4 with Eq. 6.20 on the raw (not normalised) intensities.
    M, N, J, K = a.shape
    for m in prange(1, M - 1):
        for c in range(1, N - 1):
            dm = 0.0
            dn = 0.0
            for j in range(J):
                for k in range(K):
                    u = np.float64(a[m + 1, c, j, k]) - np.float64(a[m - 1, c, j, k])
                    v = np.float64(a[m, c + 1, j, k]) - np.float64(a[m, c - 1, j, k])
                    dm += u * u
                    dn += v * v
            # d_E is the root of the sums; the gradient norm is (1/2)|(d_m, d_n)|.
            out[m, c] = 0.5 * np.sqrt(dm + dn)

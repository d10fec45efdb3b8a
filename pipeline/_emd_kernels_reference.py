"""Reference EMD kernels (the solver before issue 28): successive shortest paths.

Kept as the exactness reference for ``pipeline._emd_kernels`` (tests and the
pipeline bench time both) and as its fallback: the network simplex there hands a
pair to ``emd_l1_work`` here if it ever exceeds its pivot bound.

Design: with the L1 (Manhattan) ground distance in bins, the cost of moving
mass between two bins equals the length of a shortest path in the 4-neighbour
grid graph with unit edge costs. The dense n x n transportation problem
(Eq. 6.6-6.7) therefore has the same optimum as an uncapacitated min-cost flow
on the grid's ~2n edges (the observation behind Ling & Okada's EMD-L1, which
is the Tree-EMD the thesis used). We solve that flow exactly with successive
shortest paths in primal-dual form:

- node potentials keep every residual reduced cost >= 0 (costs are +-1 and the
  potentials integers, so reduced costs are exact integers);
- one Dijkstra per phase (bucket queue: reduced costs are small integers)
  raises the potentials up to the nearest deficit and augments along the
  path it found;
- then, a blocking flow on the zero-reduced-cost (admissible) arcs
  moves as much mass as they carry, Dinic style: a reverse BFS gives every
  node its admissible distance to a deficit, and depth-first augmentations
  follow arcs one level down with persistent current-arc pointers, so no arc
  is scanned twice per round.

Phase 1 (potentials 0 on the sources, 1 elsewhere: moves to an adjacent
deficit) needs no search and is done greedily first. Every later phase ends
with no admissible path left, so the residual shortest-path length grows by
at least 1 per phase after the first Dijkstra (which may be at distance 0,
re-routing greedy moves); it never exceeds the L1 diameter J + K - 2, so there
are at most J + K phases, each a few linear passes over the grid (blocking
flow by levels, Edmonds-Karp-like, terminates with real-valued masses). A
9 x 9 pair of random histograms takes some tens of microseconds.

Every loop has an explicit bound from this argument (phases, blocking-flow rounds per
phase, bucket-queue scan length); exceeding one returns NaN, which the public functions
raise as a RuntimeError, so no input can make a call spin forever.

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


@njit(cache=True, nogil=True, inline="always")
def _augment(flow, excess, pnode, pdir, depth):  # pragma: no cover - compiled
    # Push the bottleneck amount along the path pnode[0] -> ... -> pnode[depth]
    # (source to deficit); pdir[i] is the direction of arc i.
    s = pnode[0]
    t = pnode[depth]
    delta = min(excess[s], -excess[t])
    for i in range(depth):
        back = flow[pnode[i + 1], pdir[i] ^ 1]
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


@njit(cache=True, nogil=True)
def emd_l1_work(excess, J, K, ws):  # pragma: no cover - compiled
    """Min-cost flow for supplies ``excess`` (n,), summing to ~0; returns the cost.

    ``excess`` is consumed; ``ws`` is the scratch tuple from ``alloc_workspace``.
    """
    (
        flow,
        pi,
        dist,
        done,
        level,
        queue,
        it,
        pnode,
        pdir,
        head,
        pool_node,
        pool_next,
        nbr,
        pred,
        predd,
    ) = ws
    n = J * K
    for u in range(n):
        for d in range(4):
            flow[u, d] = 0.0
    # Phase 1 without a search: with potentials 0 on the sources and 1
    # elsewhere (what Dijkstra would set, all reduced costs >= 0), the
    # admissible paths of length 1 are the moves from a source to an adjacent
    # deficit; push them greedily. Re-routings through these moves are left
    # to the next phase, which then starts at distance 0.
    for u in range(n):
        pi[u] = 0 if excess[u] > _EPS else 1
    for u in range(n):
        if excess[u] <= _EPS:
            continue
        for d in range(4):
            v = nbr[u, d]
            if v >= 0 and excess[v] < -_EPS:
                delta = min(excess[u], -excess[v])
                flow[u, d] += delta
                excess[u] -= delta
                excess[v] += delta
                if excess[u] <= _EPS:
                    break
    phases = 0
    while True:
        phases += 1
        if phases > 2 * (J + K) + 8:
            # Cannot happen by the bound in the module docstring; a NaN makes
            # a violated invariant visible instead of looping forever.
            return np.nan
        # --- Dijkstra from every remaining source, stop at the first deficit
        # node. Reduced costs are small non-negative integers, so a circular
        # bucket queue (Dial) of C + 1 buckets replaces the heap: O(arcs + C).
        # Every reduced cost c + pi[u] - pi[v] is at most 1 + (max pi - min pi):
        # a bound from one pass over the nodes instead of all arcs.
        pmax = pi[0]
        pmin = pi[0]
        for u in range(n):
            done[u] = False
            dist[u] = _INF
            if pi[u] > pmax:
                pmax = pi[u]
            elif pi[u] < pmin:
                pmin = pi[u]
        cmax = 1 + pmax - pmin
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
                pred[u] = -1
                pool_node[npool] = u
                pool_next[npool] = head[0]
                head[0] = npool
                npool += 1
                queued += 1
        if queued == 0:
            break
        reach = _INF
        sink = -1
        cur = 0
        # Every distance is at most cmax per arc on a path of < n arcs; a bucket index
        # past that means a violated invariant (NaN below), never an endless scan.
        cur_limit = cmax * (n + 1) + 1
        while queued > 0:
            if cur > cur_limit:
                return np.nan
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
                sink = u
                break
            for d in range(4):
                v = nbr[u, d]
                if v < 0 or done[v]:
                    continue
                cost = -1 if flow[v, d ^ 1] > 0.0 else 1
                nd = cur + cost + pi[u] - pi[v]
                if nd < dist[v]:
                    dist[v] = nd
                    pred[v] = u
                    predd[v] = d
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
        # The shortest path Dijkstra found is admissible now: augment along it
        # (plain successive shortest paths).
        depth = 0
        v = sink
        while pred[v] >= 0:
            depth += 1
            v = pred[v]
        v = sink
        for i in range(depth, 0, -1):
            pnode[i] = v
            pdir[i - 1] = predd[v]
            v = pred[v]
        pnode[0] = v
        _augment(flow, excess, pnode, pdir, depth)
        # --- augment along admissible (zero reduced cost) arcs, Dinic style:
        # levels = admissible distance to the nearest deficit (reverse BFS), so
        # every search step moves one level closer to a deficit; arcs are
        # scanned with persistent current-arc pointers (the level graph is a
        # DAG, and augmenting only removes arcs from it or adds arcs upwards).
        rounds = 0
        while True:
            # Each round's blocking flow lengthens the shortest admissible path, which
            # has fewer than n arcs: more rounds than that is a violated invariant.
            rounds += 1
            if rounds > n + 1:
                return np.nan
            for u in range(n):
                level[u] = -1
            qh = 0
            qt = 0
            unlabelled = 0
            for u in range(n):
                if excess[u] < -_EPS:
                    level[u] = 0
                    queue[qt] = u
                    qt += 1
                elif excess[u] > _EPS:
                    unlabelled += 1
            # BFS runs level by level; once every source has its level, all
            # nodes on shortest admissible paths from them are labelled too.
            while qh < qt and unlabelled > 0:
                v = queue[qh]
                qh += 1
                for e in range(4):
                    u = nbr[v, e]
                    if u < 0 or level[u] >= 0:
                        continue
                    # arc u -> v; its reverse carries flow[v, e]
                    cost = -1 if flow[v, e] > 0.0 else 1
                    if cost + pi[u] - pi[v] == 0:
                        level[u] = level[v] + 1
                        queue[qt] = u
                        qt += 1
                        if excess[u] > _EPS:
                            unlabelled -= 1
            any_path = False
            for u in range(n):
                it[u] = 0
                if excess[u] > _EPS and level[u] > 0:
                    any_path = True
            if not any_path:
                break
            for s in range(n):
                while excess[s] > _EPS and level[s] > 0:
                    depth = 0
                    pnode[0] = s
                    found = False
                    while depth >= 0:
                        u = pnode[depth]
                        if depth > 0 and excess[u] < -_EPS:
                            found = True
                            break
                        advanced = False
                        while it[u] < 4:
                            d = it[u]
                            v = nbr[u, d]
                            if v >= 0 and level[v] == level[u] - 1 and level[v] >= 0:
                                cost = -1 if flow[v, d ^ 1] > 0.0 else 1
                                if cost + pi[u] - pi[v] == 0:
                                    pdir[depth] = d
                                    depth += 1
                                    pnode[depth] = v
                                    advanced = True
                                    break
                            it[u] += 1
                        if not advanced:
                            level[u] = -1  # dead end for this round
                            depth -= 1
                            if depth >= 0:
                                it[pnode[depth]] += 1
                    if not found:
                        break
                    _augment(flow, excess, pnode, pdir, depth)
    cost = 0.0
    for u in range(n):
        for d in range(4):
            cost += flow[u, d]
    return cost


@njit(cache=True, nogil=True)
def alloc_workspace(J, K):  # pragma: no cover - compiled
    n = J * K
    # Neighbour table: the searches look neighbours up thousands of times per
    # pair, an integer division each when computed on the fly.
    nbr = np.empty((n, 4), np.int64)
    for u in range(n):
        for d in range(4):
            nbr[u, d] = _neighbour(u, d, J, K)
    return (
        np.empty((n, 4)),  # flow per node and direction
        np.empty(n, np.int64),  # potentials
        np.empty(n, np.int64),  # Dijkstra distances
        np.empty(n, np.bool_),  # Dijkstra done
        np.empty(n, np.int64),  # level: admissible distance to a deficit
        np.empty(n, np.int64),  # BFS queue
        np.empty(n, np.int64),  # current-arc pointers
        np.empty(n + 1, np.int64),  # path nodes
        np.empty(n + 1, np.int64),  # path directions
        np.empty(2 * n + 8, np.int64),  # bucket heads
        np.empty(5 * n + 1, np.int64),
        np.empty(5 * n + 1, np.int64),
        nbr,
        np.empty(n, np.int64),  # Dijkstra predecessor node
        np.empty(n, np.int64),  # Dijkstra predecessor direction
    )


# emd_pair status codes: the public wrapper turns them into ValueErrors, so
# the checks cost one pass inside the kernel instead of several numpy calls.
STATUS_OK = 0
STATUS_NOT_FINITE = 1
STATUS_NEGATIVE = 2
STATUS_EMPTY_F = 3
STATUS_EMPTY_H = 4


@njit(cache=True, nogil=True)
def emd_pair(f, h):  # pragma: no cover - compiled
    # f, h: (J, K) any real dtype; normalised here (Eq. 6.8). Returns (cost, status).
    J, K = f.shape
    excess = np.empty(J * K)
    status = load_checked_pair(f, h, excess)
    if status != STATUS_OK:
        return 0.0, status
    return emd_l1_work(excess, J, K, alloc_workspace(J, K)), STATUS_OK


@njit(cache=True, nogil=True, inline="always")
def load_checked_pair(f, h, excess):  # pragma: no cover - compiled
    # f, h: (J, K); excess (J*K,) <- f/sum(f) - h/sum(h) (Eq. 6.8); returns a STATUS_*.
    J, K = f.shape
    sf = 0.0
    sh = 0.0
    for j in range(J):
        for k in range(K):
            a = np.float64(f[j, k])
            b = np.float64(h[j, k])
            if not (np.isfinite(a) and np.isfinite(b)):
                return STATUS_NOT_FINITE
            if a < 0.0 or b < 0.0:
                return STATUS_NEGATIVE
            sf += a
            sh += b
    if not sf > 0.0:
        return STATUS_EMPTY_F
    if not sh > 0.0:
        return STATUS_EMPTY_H
    for j in range(J):
        for k in range(K):
            excess[j * K + k] = np.float64(f[j, k]) / sf - np.float64(h[j, k]) / sh
    return STATUS_OK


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
        ws = alloc_workspace(J, K)
        excess = np.empty(n)
        for c in range(1, N - 1):
            dm = 0.0
            dn = 0.0
            if _load_pair(a, m + 1, c, m - 1, c, excess, J, K):
                dm = emd_l1_work(excess, J, K, ws)
            if _load_pair(a, m, c + 1, m, c - 1, excess, J, K):
                dn = emd_l1_work(excess, J, K, ws)
            out[m, c] = 0.5 * np.sqrt(dm * dm + dn * dn)

"""Numba kernels for the Earth Mover's Distance with L1 ground distance on a grid.

With the L1 (Manhattan) ground distance in bins, moving mass between two bins
costs the length of a shortest path in the 4-neighbour grid graph with unit
edges, so the dense n x n transportation problem (Eq. 6.6-6.7) has the same
optimum as an uncapacitated min-cost flow on the grid's ~2n edges (Ling &
Okada's EMD-L1, the Tree-EMD the thesis used). Each edge carries a signed flow
x_e at cost |x_e|.

General grids: a network simplex on that graph.

- A basis is a spanning tree of the grid. Because every edge may carry flow in
  either direction, *every* spanning tree is primal feasible for *every*
  supply vector: its flows are the subtree sums. Each solve starts from a
  greedy shortest-path tree rooted at the centre bin (issue 28, second round):
  nodes are taken farthest first, and each hangs from whichever of its (at
  most two) steps toward the root has the partial subtree sum whose magnitude
  its own sum raises least (ties, as when both share its sign: the smaller
  result). Its flows, depths and potentials come out of that one pass, no tree
  search. Pivots per 9 x 9 pair of the bench's 4f maps: 42.9 / 40.1 (random /
  lens-like) from the comb (every vertical edge and the middle row) of the
  first version, 31.1 / 27.7 hanging each node where its partial sum cancels
  most, 25.2 / 21.7 with the rule above. Measured and rejected: Kruskal trees
  on |b_u + b_v| or agglomerating clusters of least |sum| (39-45 pivots: long
  paths accumulate flow); a warm start from the neighbouring pair's optimal
  tree (53 / 48 pivots against the comb's 44 / 38, and deeper trees: the
  noise floor makes neighbouring pairs' differences no more alike than random
  ones); sorting each distance layer by |sum| (6 % fewer pivots, the sort
  costs as much).
- Potentials are integers (pi_v = pi_u + 1 along every basic arc u -> v); the
  basis is optimal iff |pi_u - pi_v| <= 1 on every grid edge (the dual of the
  L1 transport: 1-Lipschitz potentials). Tree edges satisfy it with equality,
  so pricing needs no membership test: Dantzig's rule, the largest
  |pi_u - pi_v|. The potentials are stored as int32 shifted left past an edge
  code (1 .. 2n), so an edge's key is |difference| | code and one vectorised
  int32 max over both directions gives the largest violation and, among equal
  ones, the edge of the largest code: the codes rank edges nearest the root
  first (sum of the ends' L1 distances to it), 25.2 -> 22.9 / 21.7 -> 19.3
  pivots against the first edge in storage order (the last: 25.0 / 21.3; a
  fixed random order: 25.2 / 21.6; farthest first: 27.2 / 23.8). Block search
  and first-eligible pricing were measured (first version): ~30 % more pivots
  for no net gain.
- Pivots keep the tree strongly feasible (zero-flow basic arcs point to the
  root; the leaving arc is the last blocking arc on the cycle from its apex,
  Cunningham's rule), which rules out cycling; the re-hung subtree's depths
  and potentials are updated by a breadth-first pass over that subtree only,
  its children appended branch-free (a slot per direction, the count advanced
  by the direction's tree bit).
- The tree is stored per node, not per edge: parent, direction to the parent,
  flow on the parent edge and which of its two arcs is basic, depth, and a
  4-bit mask of the node's tree edges, as rows of three tables (int64, float,
  int32) plus a stats vector: a compiled call increfs and decrefs every array
  it unpacks (~1 us per pair for the 16 separate arrays of the first version).
  Indices are cast to unsigned so numba drops its negative-index wraparound.
  A random 9 x 9 pair takes ~23 pivots with ~15-edge cycles and ~13-node
  re-hung subtrees; ~10 us per pair on one core of this machine (AMD EPYC,
  2 GHz), of which ~2 us builds the initial tree.
- The result is sum |x_e| over the final tree (exact up to float rounding:
  flows are the tree's subtree sums updated by the pivots' amounts).
- A pivot bound far above anything observed is kept; past it the pair is
  handed to the reference solver (``pipeline._emd_kernels_reference``,
  successive shortest paths), so no input can make a call spin forever and the
  answer stays exact.

3 x 3 grids (the scanner's PSD-like angular grid): the dual is solved in
closed form. By total unimodularity an optimal dual is an integer
1-Lipschitz function on the grid graph; fix the centre at 0, the four edge
bins then take -1, 0 or 1, and each corner independently takes the best value
within 1 of its two edge neighbours. A 3-state dynamic programme around the
ring of edge bins (27 x 3 table lookups) gives the exact maximum.

Shortcuts that are exact by construction: identical normalised histograms
(excess all exactly 0) give 0 without a solve; a 1 x K or J x 1 grid's tree
is the whole graph, so the simplex ends without a pivot (the CDF formula).
The separable bound (1-D EMDs of the two marginals) is not used: it equals
the EMD on under 1 % of random 9 x 9 pairs, so checking it costs more than it
saves.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from pipeline import _emd_kernels_reference as _ref

# Indices are cast to unsigned in the simplex: numba then skips its negative-index
# wraparound (a compare and select on every access, on the tree walks' critical path).
_U = np.uint64

# Reorderable float sums for the Euclidean stencil (NaN/inf still propagate).
_FM = {"reassoc", "contract"}


@njit(cache=True, nogil=True)
def _emd_3x3(b):  # pragma: no cover - compiled
    # Exact dual for the 3 x 3 grid (module docstring): nodes 0 1 2 / 3 4 5 / 6 7 8,
    # centre 4 at 0, edge bins 1 3 5 7 in {-1, 0, 1}, corners 0 (1, 3), 2 (1, 5),
    # 6 (3, 7), 8 (5, 7) each at their best value within 1 of both neighbours.
    g0 = np.empty((3, 3))
    g2 = np.empty((3, 3))
    g6 = np.empty((3, 3))
    g8 = np.empty((3, 3))
    for p in range(3):
        for q in range(3):
            lo = max(p, q) - 2  # max(m_p, m_q) - 1 with m = index - 1
            hi = min(p, q)  # min(m_p, m_q) + 1
            g0[p, q] = b[0] * (hi if b[0] > 0.0 else lo)
            g2[p, q] = b[2] * (hi if b[2] > 0.0 else lo)
            g6[p, q] = b[6] * (hi if b[6] > 0.0 else lo)
            g8[p, q] = b[8] * (hi if b[8] > 0.0 else lo)
    best = -np.inf
    for i1 in range(3):
        # A[i3]: node 3's term and corner 0; B[i7]: best over i3 plus corner 6 and node 7;
        # C[i5]: best over i7 plus corner 8, node 5 and corner 2 (which closes the ring).
        a0 = b[3] * (0 - 1) + g0[i1, 0]
        a1 = g0[i1, 1]
        a2 = b[3] + g0[i1, 2]
        c_best = -np.inf
        b_vals0 = max(a0 + g6[0, 0], a1 + g6[1, 0], a2 + g6[2, 0]) - b[7]
        b_vals1 = max(a0 + g6[0, 1], a1 + g6[1, 1], a2 + g6[2, 1])
        b_vals2 = max(a0 + g6[0, 2], a1 + g6[1, 2], a2 + g6[2, 2]) + b[7]
        for i5 in range(3):
            c = max(b_vals0 + g8[i5, 0], b_vals1 + g8[i5, 1], b_vals2 + g8[i5, 2])
            c += b[5] * (i5 - 1) + g2[i1, i5]
            if c > c_best:
                c_best = c
        total = c_best + b[1] * (i1 - 1)
        if total > best:
            best = total
    return best


# Workspace layout (a tuple of four arrays, not one array per field: every array a
# compiled call unpacks costs an atomic incref and decref, ~1 us per pair for 16).
# Rows of the int64 table iw (n + 4 columns):
_TM = 0  # tree edges per node, bit d = direction d (+1, -1, +K, -K)
_PAR = 1  # parent node (-1 at the root)
_PDIR = 2  # direction from a node to its parent
_DEP = 3  # depth
_BUP = 4  # 1 where the basic arc of the parent edge is node -> parent
_ORD = 5  # queue of a re-hung subtree
_PU = 6  # the cycle's nodes below the apex, u side
_PV = 7  # and v side
_DIST = 8  # L1 distance to the root (the centre bin)
_GORD = 9  # the nodes but the root by decreasing distance to it
_CV = 10  # direction of the vertical step toward the root (the horizontal one if none)
_CH = 11  # and of the horizontal one (the vertical one if none)
_MISC = 12  # node offset per direction (4), key shift, key mask
_EC = 13  # the edge of each pricing code (e < n: horizontal edge e, else vertical e - n)
_NI = 14
# rows of the float table fw (n columns)
_FUP = 0  # flow on the parent edge, node -> parent positive
_SUP = 1  # supplies being summed over subtrees
# rows of the int32 table pw (n columns)
_PI = 0  # potentials times 2**sh (|pi| < n, sh the key shift)
_HM = 1  # all ones where (w, w + 1) is a grid edge, 0 at the row ends
_RH = 2  # pricing code of horizontal edge w (1 .. 2n, the larger wins a tie)
_RV = 3  # and of vertical edge w
#: the largest grid the int32 pricing keys hold (|key| < 8 n**2); larger ones go
#: to the reference solver
_NMAX = 16000
#: ws[STATS]: pivots, pairs handed to the reference solver, pivot bound
STATS = 3


@njit(cache=True, nogil=True)
def alloc_workspace(J, K):  # pragma: no cover - compiled
    """Scratch for ``tree_emd`` on a J x K grid: (iw, fw, pw, stats)."""
    n = J * K
    iw = np.zeros((_NI, 2 * n + 4), np.int64)
    fw = np.zeros((2, n))
    pw = np.zeros((4, n), np.int32)
    stats = np.zeros(3, np.int64)
    stats[2] = 40 * n + 200
    iw[_MISC, 0] = 1
    iw[_MISC, 1] = -1
    iw[_MISC, 2] = K
    iw[_MISC, 3] = -K
    sh = 1
    while (1 << sh) <= 2 * n:
        sh += 1
    iw[_MISC, 4] = sh
    iw[_MISC, 5] = (1 << sh) - 1
    jr = J // 2
    kr = K // 2
    for j in range(J):
        for k in range(K):
            u = j * K + k
            iw[_DIST, u] = abs(j - jr) + abs(k - kr)
            iw[_CV, u] = 2 if j < jr else (3 if j > jr else -1)
            iw[_CH, u] = 0 if k < kr else (1 if k > kr else -1)
            # one step toward the root on its row or column: both candidates are it
            if j == jr:
                iw[_CV, u] = iw[_CH, u]
            if k == kr:
                iw[_CH, u] = iw[_CV, u]
            pw[_HM, u] = 0 if k == K - 1 else -1
    # counting sorts (an emd_pair call allocates its workspace: keep this O(n))
    nd = J + K  # distances to the root are < nd, edge ends' sums < 2 nd
    cnt = np.zeros(2 * nd + 1, np.int64)
    for u in range(n):
        cnt[iw[_DIST, u]] += 1
    # the nodes but the root by decreasing distance, storage order within a distance
    start = np.zeros(2 * nd + 1, np.int64)
    pos = 0
    for dd in range(nd - 1, 0, -1):
        start[dd] = pos
        pos += cnt[dd]
    for u in range(n):
        dd = iw[_DIST, u]
        if dd > 0:
            iw[_GORD, start[dd]] = u
            start[dd] += 1
    # pricing codes: among equally violated edges the one nearest the root wins (the
    # sum of its ends' distances; then the later edge), ~9 % fewer pivots than the
    # first edge in storage order. Codes 1 .. 2n rise with that priority.
    ck = np.empty(2 * n, np.int64)
    cnt[:] = 0
    for j in range(J):
        for k in range(K):
            w = j * K + k
            # horizontal edge w -> (j, k + 1), vertical n + w -> (j + 1, k); the ones
            # past the last column or row are never priced (no integer division here:
            # ~40 cycles each on this CPU)
            ck[w] = iw[_DIST, w] + abs(j - jr) + abs(min(k + 1, K - 1) - kr)
            ck[n + w] = iw[_DIST, w] + abs(min(j + 1, J - 1) - jr) + abs(k - kr)
    for e in range(2 * n):
        cnt[ck[e]] += 1
    pos = 1
    for dd in range(2 * nd, -1, -1):
        start[dd] = pos
        pos += cnt[dd]
    for e in range(2 * n):
        code = start[ck[e]]
        start[ck[e]] += 1
        if e < n:
            pw[_RH, e] = code
        else:
            pw[_RV, e - n] = code
        iw[_EC, code] = e
    return iw, fw, pw, stats


@njit(cache=True, nogil=True, inline="always")
def _push_children(iw, w, qt, K):  # pragma: no cover - compiled
    """Append node ``w``'s children in the tree (its tree edges less the one to its
    parent) to the re-hung subtree's queue at ``qt``; returns the new tail. Branch-free:
    a slot is written for every direction, the tail advances by the direction's bit."""
    mk = iw[_TM, _U(w)] & ~(1 << iw[_PDIR, _U(w)])
    iw[_ORD, _U(qt)] = w + 1
    qt += mk & 1
    iw[_ORD, _U(qt)] = w - 1
    qt += (mk >> 1) & 1
    iw[_ORD, _U(qt)] = w + K
    qt += (mk >> 2) & 1
    iw[_ORD, _U(qt)] = w - K
    qt += (mk >> 3) & 1
    return qt


@njit(cache=True, nogil=True)
def tree_emd(b, J, K, ws):  # pragma: no cover - compiled
    """EMD for the supplies ``b`` (n,), summing to ~0; ``b`` is not modified.

    Starts from the greedy shortest-path tree (module docstring); returns the cost.
    """
    iw, fw, pw, stats = ws
    n = J * K
    if n == 1:
        return 0.0
    nonzero = False
    for u in range(n):
        if b[u] != 0.0:
            nonzero = True
            break
    if not nonzero:
        return 0.0  # identical normalised histograms
    if n > _NMAX:
        for w in range(n):
            fw[_SUP, _U(w)] = b[w]
        return _ref.emd_l1_work(fw[_SUP], J, K, _ref.alloc_workspace(J, K))
    root = (J // 2) * K + K // 2
    sh = iw[_MISC, 4]
    lowmask = iw[_MISC, 5]
    one = np.int32(1 << sh)
    # --- the greedy initial tree: farthest nodes first, each hangs from the step
    # toward the root where its subtree sum adds the least to the partial sum's
    # magnitude there (ties, as when both have its sign: the smaller result)
    for u in range(n):
        iw[_TM, _U(u)] = 0
        fw[_SUP, _U(u)] = b[u]
    for i in range(n - 1):
        u = iw[_GORD, _U(i)]
        s = fw[_SUP, _U(u)]
        dv = iw[_CV, _U(u)]
        dh = iw[_CH, _U(u)]
        ph = fw[_SUP, _U(u + iw[_MISC, _U(dh)])]
        pv = fw[_SUP, _U(u + iw[_MISC, _U(dv)])]
        rh = abs(ph + s)
        rv = abs(pv + s)
        # branch-free: the choice is a coin toss to the branch predictor
        d = dv + (dh - dv) * np.int64(rh - abs(ph) + 1e-9 * rh < rv - abs(pv) + 1e-9 * rv)
        p = u + iw[_MISC, _U(d)]
        fw[_SUP, _U(p)] += s
        iw[_PAR, _U(u)] = p
        iw[_PDIR, _U(u)] = d
        fw[_FUP, _U(u)] = s
        iw[_BUP, _U(u)] = np.int64(s >= 0.0)  # zero flow points to the root
        iw[_DEP, _U(u)] = iw[_DIST, _U(u)]
        iw[_TM, _U(u)] |= 1 << d
        iw[_TM, _U(p)] |= 1 << (d ^ 1)
    iw[_PAR, _U(root)] = -1
    iw[_PDIR, _U(root)] = -1
    iw[_DEP, _U(root)] = 0
    # potentials: pi rises by 1 along every basic arc (parents before children)
    pw[_PI, _U(root)] = 0
    for i in range(n - 2, -1, -1):
        w = iw[_GORD, _U(i)]
        pw[_PI, _U(w)] = pw[_PI, _U(iw[_PAR, _U(w)])] + one - 2 * one * iw[_BUP, _U(w)]
    # --- pivots
    pivots = 0
    cap = stats[2]
    while True:
        # Dantzig: the largest |pi_u - pi_v| over the edges (tree edges have 1). The
        # potentials are stored shifted left past an edge index code, so an edge's
        # |difference| | code is its key, and one int32 max over both directions (a
        # flat pass the compiler vectorises, 8 lanes; the row ends masked to 0) gives
        # the largest violation and its first edge, horizontal first.
        kh = np.int32(0)
        for w in range(_U(n - K)):
            t = np.int32(pw[_PI, _U(w)] - pw[_PI, _U(w + _U(1))])
            t2 = np.int32(pw[_PI, _U(w)] - pw[_PI, _U(w + _U(K))])
            kh = max(kh, np.int32((max(t, np.int32(-t)) & pw[_HM, _U(w)]) | pw[_RH, _U(w)]))
            kh = max(kh, np.int32(max(t2, np.int32(-t2)) | pw[_RV, _U(w)]))
        for w in range(_U(n - K), _U(n - 1)):
            t = np.int32(pw[_PI, _U(w)] - pw[_PI, _U(w + _U(1))])
            kh = max(kh, np.int32((max(t, np.int32(-t)) & pw[_HM, _U(w)]) | pw[_RH, _U(w)]))
        key = np.int64(kh)
        if (key >> sh) <= 1:
            break
        e = iw[_EC, _U(key & lowmask)]
        if e < n:
            u = e
            din = 0
        else:
            u = e - n
            din = 2
        v = u + (1 if din == 0 else K)
        if pw[_PI, _U(u)] > pw[_PI, _U(v)]:
            # the entering arc runs uphill: v -> u
            u, v = v, u
            din ^= 1
        pivots += 1
        if pivots > cap:
            # Not seen in practice (strongly feasible trees do not cycle); stay exact.
            stats[1] += 1
            for w in range(n):
                fw[_SUP, _U(w)] = b[w]
            return _ref.emd_l1_work(fw[_SUP], J, K, _ref.alloc_workspace(J, K))
        # ratio test around the cycle u -> v -> (tree, up) -> apex -> (tree, down) -> u:
        # the u side is traversed downwards (blocking where the basic arc points up),
        # the v side upwards (blocking where it points down)
        a = u
        c = v
        th_u = np.inf
        q_u = -1
        th_v = np.inf
        q_v = -1
        nu = 0
        nv = 0
        while iw[_DEP, _U(a)] > iw[_DEP, _U(c)]:
            amt = fw[_FUP, _U(a)] if iw[_BUP, _U(a)] else np.inf
            if amt < th_u:
                th_u = amt
                q_u = a
            iw[_PU, _U(nu)] = a
            nu += 1
            a = iw[_PAR, _U(a)]
        while iw[_DEP, _U(c)] > iw[_DEP, _U(a)]:
            amt = np.inf if iw[_BUP, _U(c)] else -fw[_FUP, _U(c)]
            if amt <= th_v:
                th_v = amt
                q_v = c
            iw[_PV, _U(nv)] = c
            nv += 1
            c = iw[_PAR, _U(c)]
        while a != c:
            amt = fw[_FUP, _U(a)] if iw[_BUP, _U(a)] else np.inf
            if amt < th_u:
                th_u = amt
                q_u = a
            iw[_PU, _U(nu)] = a
            nu += 1
            a = iw[_PAR, _U(a)]
            amt = np.inf if iw[_BUP, _U(c)] else -fw[_FUP, _U(c)]
            if amt <= th_v:
                th_v = amt
                q_v = c
            iw[_PV, _U(nv)] = c
            nv += 1
            c = iw[_PAR, _U(c)]
        if th_v <= th_u:
            theta = th_v
            q = q_v
            on_u = False
        else:
            theta = th_u
            q = q_u
            on_u = True
        if theta < 0.0:
            theta = 0.0
        if theta > 0.0:
            for i in range(nu):
                fw[_FUP, _U(iw[_PU, _U(i)])] -= theta
            for i in range(nv):
                fw[_FUP, _U(iw[_PV, _U(i)])] += theta
        # the leaving edge q -> par[q] and the entering edge u -> v (direction din)
        pq = iw[_PAR, _U(q)]
        dq = iw[_PDIR, _U(q)]
        iw[_TM, _U(q)] &= ~(1 << dq)
        iw[_TM, _U(pq)] &= ~(1 << (dq ^ 1))
        iw[_TM, _U(u)] |= 1 << din
        iw[_TM, _U(v)] |= 1 << (din ^ 1)
        # re-hang the subtree below the leaving edge from the entering edge,
        # reversing the tree path from s0 (u or v) up to q
        if on_u:
            s0 = u
            t0 = v
            f0 = theta
            b0 = 1
            d0 = din
        else:
            s0 = v
            t0 = u
            f0 = -theta
            b0 = 0
            d0 = din ^ 1
        w = s0
        prev = t0
        while True:
            nxt = iw[_PAR, _U(w)]
            nf = fw[_FUP, _U(w)]
            nb = iw[_BUP, _U(w)]
            nd = iw[_PDIR, _U(w)]
            iw[_PAR, _U(w)] = prev
            fw[_FUP, _U(w)] = f0
            iw[_BUP, _U(w)] = b0
            iw[_PDIR, _U(w)] = d0
            if w == q:
                break
            prev = w
            f0 = -nf
            b0 = 1 - nb
            d0 = nd ^ 1
            w = nxt
        # the subtree's potentials shift by one amount, its depths are re-derived:
        # a queue whose children are appended branch-free (a slot is written for
        # every direction, the count advances by the direction's tree bit)
        p_new = pw[_PI, _U(t0)] + (-one if iw[_BUP, _U(s0)] else one)
        delta = p_new - pw[_PI, _U(s0)]
        iw[_DEP, _U(s0)] = iw[_DEP, _U(t0)] + 1
        pw[_PI, _U(s0)] = p_new
        qt = _push_children(iw, s0, 0, K)
        qh = 0
        while qh < qt:
            w = iw[_ORD, _U(qh)]
            qh += 1
            iw[_DEP, _U(w)] = iw[_DEP, _U(iw[_PAR, _U(w)])] + 1
            pw[_PI, _U(w)] += delta
            qt = _push_children(iw, w, qt, K)
    stats[0] += pivots
    cost = 0.0
    for w in range(n):
        if w != root:
            cost += abs(fw[_FUP, _U(w)])
    return cost


@njit(cache=True, nogil=True, inline="always")
def _solve(b, J, K, ws):  # pragma: no cover - compiled
    if J == 3 and K == 3:
        return _emd_3x3(b)
    return tree_emd(b, J, K, ws)


# emd_pair status codes: the public wrapper turns them into ValueErrors, so
# the checks cost one pass inside the kernel instead of several numpy calls.
STATUS_OK = _ref.STATUS_OK
STATUS_NOT_FINITE = _ref.STATUS_NOT_FINITE
STATUS_NEGATIVE = _ref.STATUS_NEGATIVE
STATUS_EMPTY_F = _ref.STATUS_EMPTY_F
STATUS_EMPTY_H = _ref.STATUS_EMPTY_H


@njit(cache=True, nogil=True)
def emd_pair(f, h):  # pragma: no cover - compiled
    # f, h: (J, K) any real dtype; normalised here (Eq. 6.8). Returns (cost, status).
    J, K = f.shape
    b = np.empty(J * K)
    status = _ref.load_checked_pair(f, h, b)
    if status != STATUS_OK:
        return 0.0, status
    if J == 3 and K == 3:
        return _emd_3x3(b), STATUS_OK
    return tree_emd(b, J, K, alloc_workspace(J, K)), STATUS_OK


@njit(cache=True, nogil=True)
def emd_batch(f, h, out):  # pragma: no cover - compiled
    # EMD of every pair (f[i], h[i]), f and h (P, J, K) of non-negative histograms with
    # light in them (not checked here), into out (P,): one workspace for all pairs.
    P, J, K = f.shape
    n = J * K
    ws = alloc_workspace(J, K)
    b = np.empty(n)
    for i in range(P):
        sf = 0.0
        sh = 0.0
        for j in range(J):
            for k in range(K):
                sf += np.float64(f[i, j, k])
                sh += np.float64(h[i, j, k])
        for j in range(J):
            for k in range(K):
                b[j * K + k] = np.float64(f[i, j, k]) / sf - np.float64(h[i, j, k]) / sh
        out[i] = _solve(b, J, K, ws)


@njit(cache=True, nogil=True, inline="always")
def _load_pair(a, m1, n1, m2, n2, excess, J, K):  # pragma: no cover - compiled
    # One pair's normalised histogram difference, as the old kernel's loader but with
    # unsigned indices and one reciprocal per histogram (a product per bin, not a
    # division: the difference may move by an ulp, the EMD by ~1e-16 relative).
    s1 = 0.0
    s2 = 0.0
    for j in range(J):
        for k in range(K):
            s1 += np.float64(a[_U(m1), _U(n1), _U(j), _U(k)])
            s2 += np.float64(a[_U(m2), _U(n2), _U(j), _U(k)])
    if s1 <= 0.0 or s2 <= 0.0:
        return False
    r1 = 1.0 / s1
    r2 = 1.0 / s2
    for j in range(J):
        for k in range(K):
            excess[_U(j * K + k)] = (
                np.float64(a[_U(m1), _U(n1), _U(j), _U(k)]) * r1
                - np.float64(a[_U(m2), _U(n2), _U(j), _U(k)]) * r2
            )
    return True


@njit(cache=True, nogil=True, parallel=True)
def emd_gradient(a, out):  # pragma: no cover - compiled
    # Eq. 6.4 with the EMD; a pair where one side carries no light has no
    # normalised histogram (Eq. 6.8) and contributes 0. One workspace per row;
    # every pair starts from its own greedy tree (a warm start from the
    # neighbouring pair's optimal tree measured slower: see the module docstring).
    M, N, J, K = a.shape
    n = J * K
    for m in prange(1, M - 1):
        ws = alloc_workspace(J, K)
        b = np.empty(n)
        for c in range(1, N - 1):
            dm = 0.0
            dn = 0.0
            if _load_pair(a, m + 1, c, m - 1, c, b, J, K):
                dm = _solve(b, J, K, ws)
            if _load_pair(a, m, c + 1, m, c - 1, b, J, K):
                dn = _solve(b, J, K, ws)
            out[m, c] = 0.5 * np.sqrt(dm * dm + dn * dn)


@njit(cache=True, nogil=True, parallel=True, fastmath=_FM)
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

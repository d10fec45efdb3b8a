"""Numba kernels of the purpose-built ray tracer (private).

One ray at a time, inside ``prange`` over beams or camera pixels: find the
nearest crossing of any primitive (analytic for spheres, planes and
cylinders; marching plus bisection for height fields and undulated
cylinders), classify the media just before and after it, and refract (Snell),
reflect (total internal reflection), absorb (opaque or Beer) or pass on.
Fresnel transmission is applied only when a setup asks for it; the reflected
part is then dropped (no ray splitting), which is what every setup here
needs. The array layouts are documented in :mod:`sim._compile`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

TRACER_VERSION = "1"

EPS_T = 1e-7  # mm: skip crossings closer than this (the one just handled)
EPS_CLASS = 1e-6  # mm: offset used to classify the media on both sides of a crossing
MAX_EVENTS = 64

ESCAPED, ABSORBED, LOST = 0, 1, 2


@njit(cache=True, nogil=True)
def _local(pr, px, py, pz):
    qx, qy, qz = px - pr[1], py - pr[2], pz - pr[3]
    return (pr[4] * qx + pr[5] * qy + pr[6] * qz,
            pr[7] * qx + pr[8] * qy + pr[9] * qz,
            pr[10] * qx + pr[11] * qy + pr[12] * qz)


@njit(cache=True, nogil=True)
def _local_dir(pr, dx, dy, dz):
    return (pr[4] * dx + pr[5] * dy + pr[6] * dz,
            pr[7] * dx + pr[8] * dy + pr[9] * dz,
            pr[10] * dx + pr[11] * dy + pr[12] * dz)


@njit(cache=True, nogil=True)
def _world_dir(pr, lx, ly, lz):
    return (pr[4] * lx + pr[7] * ly + pr[10] * lz,
            pr[5] * lx + pr[8] * ly + pr[11] * lz,
            pr[6] * lx + pr[9] * ly + pr[12] * lz)


@njit(cache=True, nogil=True)
def _height(pr, feats, x, y):
    """Height field value and gradient at local (x, y): base sphere sag plus features."""
    c = pr[15]
    r2 = x * x + y * y
    s = 1.0 - c * c * r2
    if s < 1e-12:
        s = 1e-12
    root = math.sqrt(s)
    h = c * r2 / (1.0 + root)
    # d(sag)/dr * r-hat: c * r / sqrt(1 - c^2 r^2)
    g = c / root
    hx = g * x
    hy = g * y
    start = int(pr[13])
    for i in range(start, start + int(pr[14])):
        f = feats[i]
        if x < f[1] or x > f[3] or y < f[2] or y > f[4]:
            continue
        u = f[7] * x + f[8] * y
        if f[0] == 0.0:  # ripple
            k = 2.0 * math.pi / f[6]
            arg = k * u + f[9]
            h += f[5] * math.sin(arg)
            dd = f[5] * k * math.cos(arg)
        else:  # prism row: zero-mean sawtooth of slope tan(angle)
            s2 = u / f[6] + f[9] / (2.0 * math.pi)
            frac = s2 - math.floor(s2)
            h += f[5] * f[6] * (frac - 0.5)
            dd = f[5]
        hx += dd * f[7]
        hy += dd * f[8]
    return h, hx, hy


@njit(cache=True, nogil=True)
def _implicit(pr, feats, lx, ly, lz):
    """Signed implicit value (< 0 inside) of a marched primitive in local coordinates."""
    if pr[0] == 3.0:
        h, _, _ = _height(pr, feats, lx, ly)
        return lz - h
    rho = math.sqrt(lx * lx + ly * ly)
    return rho - (pr[13] + pr[14] * math.sin(2.0 * math.pi * lz / pr[15] + pr[16]))


@njit(cache=True, nogil=True)
def _slab(p, d, lo, hi, t0, t1):
    if abs(d) < 1e-300:
        if p < lo or p > hi:
            return 1.0, 0.0
        return t0, t1
    a = (lo - p) / d
    b = (hi - p) / d
    if a > b:
        a, b = b, a
    return max(t0, a), min(t1, b)


@njit(cache=True, nogil=True)
def _march(pr, feats, lx, ly, lz, ldx, ldy, ldz, ta, tb, step):
    """First sign change of the implicit function on [ta, tb], refined by bisection."""
    if ta >= tb:
        return np.inf
    f0 = _implicit(pr, feats, lx + ta * ldx, ly + ta * ldy, lz + ta * ldz)
    t_prev = ta
    t = ta
    while t < tb:
        t = min(t + step, tb)
        f1 = _implicit(pr, feats, lx + t * ldx, ly + t * ldy, lz + t * ldz)
        if (f0 < 0.0) != (f1 < 0.0):
            a, b = t_prev, t
            for _ in range(60):
                m = 0.5 * (a + b)
                fm = _implicit(pr, feats, lx + m * ldx, ly + m * ldy, lz + m * ldz)
                if (fm < 0.0) == (f0 < 0.0):
                    a = m
                else:
                    b = m
                if b - a < 1e-11:
                    break
            return 0.5 * (a + b)
        f0 = f1
        t_prev = t
    return np.inf


@njit(cache=True, nogil=True)
def _intersect(pr, feats, px, py, pz, dx, dy, dz, tmin):
    """Distance to the next crossing of primitive ``pr`` beyond ``tmin`` (inf if none)."""
    kind = pr[0]
    if kind == 0.0:  # spheres ignore their rotation: stay in world coordinates (fast path)
        lx, ly, lz = px - pr[1], py - pr[2], pz - pr[3]
        ldx, ldy, ldz = dx, dy, dz
    else:
        lx, ly, lz = _local(pr, px, py, pz)
        ldx, ldy, ldz = _local_dir(pr, dx, dy, dz)
    if kind == 0.0 or kind == 2.0:  # sphere / cylinder about local z
        r = pr[13]
        if kind == 0.0:
            a = 1.0
            b = lx * ldx + ly * ldy + lz * ldz
            c = lx * lx + ly * ly + lz * lz - r * r
        else:
            a = ldx * ldx + ldy * ldy
            if a < 1e-300:
                return np.inf
            b = lx * ldx + ly * ldy
            c = lx * lx + ly * ly - r * r
        disc = b * b - a * c
        if disc < 0.0:
            return np.inf
        s = math.sqrt(disc)
        # numerically stable roots
        q = -(b + s) if b >= 0.0 else -(b - s)
        t1 = q / a
        t2 = c / q if q != 0.0 else t1
        if t1 > t2:
            t1, t2 = t2, t1
        if t1 > tmin:
            return t1
        if t2 > tmin:
            return t2
        return np.inf
    if kind == 1.0:  # plane z = 0
        if abs(ldz) < 1e-300:
            return np.inf
        t = -lz / ldz
        return t if t > tmin else np.inf
    if kind == 3.0:  # height field, bounded by its z range and lateral extent
        ta, tb = _slab(lz, ldz, pr[16], pr[17], tmin, 1e30)
        ta, tb = _slab(lx, ldx, -pr[18], pr[18], ta, tb)
        ta, tb = _slab(ly, ldy, -pr[19], pr[19], ta, tb)
        if tb > ta + 1e6:
            tb = ta + 1e6
        return _march(pr, feats, lx, ly, lz, ldx, ldy, ldz, ta, tb, pr[20])
    # undulated cylinder: bounded by the cylinder of radius R + A and its half length
    rr = pr[13] + pr[14]
    ta, tb = _slab(lz, ldz, -pr[17] - 1.0, pr[17] + 1.0, tmin, 1e30)
    a = ldx * ldx + ldy * ldy
    c = lx * lx + ly * ly - rr * rr
    if a < 1e-300:
        if c > 0.0:
            return np.inf
    else:
        b = lx * ldx + ly * ldy
        disc = b * b - a * c
        if disc < 0.0:
            return np.inf
        s = math.sqrt(disc)
        ta = max(ta, (-b - s) / a)
        tb = min(tb, (-b + s) / a)
    return _march(pr, feats, lx, ly, lz, ldx, ldy, ldz, ta, tb, pr[18])


@njit(cache=True, nogil=True)
def _normal(pr, feats, px, py, pz):
    """Unit normal (world, outward of the primitive's inside) at a point on its surface."""
    kind = pr[0]
    if kind == 0.0:
        nx, ny, nz = px - pr[1], py - pr[2], pz - pr[3]
        norm = math.sqrt(nx * nx + ny * ny + nz * nz)
        return nx / norm, ny / norm, nz / norm
    lx, ly, lz = _local(pr, px, py, pz)
    if kind == 0.0:
        nx, ny, nz = lx, ly, lz
    elif kind == 1.0:
        nx, ny, nz = 0.0, 0.0, 1.0
    elif kind == 2.0:
        nx, ny, nz = lx, ly, 0.0
    elif kind == 3.0:
        _, hx, hy = _height(pr, feats, lx, ly)
        nx, ny, nz = -hx, -hy, 1.0
    else:
        rho = math.sqrt(lx * lx + ly * ly) + 1e-300
        k = 2.0 * math.pi / pr[15]
        nx, ny, nz = lx / rho, ly / rho, -pr[14] * k * math.cos(k * lz + pr[16])
    wx, wy, wz = _world_dir(pr, nx, ny, nz)
    norm = math.sqrt(wx * wx + wy * wy + wz * wz)
    return wx / norm, wy / norm, wz / norm


@njit(cache=True, nogil=True)
def _inside(pr, feats, px, py, pz):
    kind = pr[0]
    if kind == 0.0:
        qx, qy, qz = px - pr[1], py - pr[2], pz - pr[3]
        return qx * qx + qy * qy + qz * qz < pr[13] * pr[13]
    lx, ly, lz = _local(pr, px, py, pz)
    if kind == 1.0:
        return lz < 0.0
    if kind == 2.0:
        return lx * lx + ly * ly < pr[13] * pr[13]
    return _implicit(pr, feats, lx, ly, lz) < 0.0


@njit(cache=True, nogil=True)
def _terms_hold(prims, feats, terms, start, count, px, py, pz):
    for t in range(start, start + count):
        if _inside(prims[terms[t, 0]], feats, px, py, pz) != (terms[t, 1] == 1):
            return False
    return True


@njit(cache=True, nogil=True)
def _medium_at(prims, feats, media, terms, px, py, pz):
    """Index of the first medium containing the point, -1 for the ambient air."""
    for m in range(media.shape[0]):
        if _terms_hold(prims, feats, terms, int(media[m, 3]), int(media[m, 4]), px, py, pz):
            return m
    return -1


@njit(cache=True, nogil=True)
def _mix(a, b):
    """splitmix64-style hash of two integers -> uint64."""
    z = np.uint64(a) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(b) + np.uint64(0x632BE59BD9B4E019)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(cache=True, nogil=True)
def _unit(h):
    return (float(h >> np.uint64(11)) + 0.5) / 9007199254740992.0


@njit(cache=True, nogil=True)
def _perturb(scratches, frame, start, count, px, py, pz, nx, ny, nz):
    """Tilt the normal by a seeded Gaussian inside a scratch strip (constant per grain)."""
    qx, qy, qz = px - frame[0], py - frame[1], pz - frame[2]
    x = frame[3] * qx + frame[4] * qy + frame[5] * qz
    y = frame[6] * qx + frame[7] * qy + frame[8] * qz
    for i in range(start, start + count):
        s = scratches[i]
        ex, ey = s[3] - s[1], s[4] - s[2]
        ll = ex * ex + ey * ey
        u = 0.0 if ll == 0.0 else ((x - s[1]) * ex + (y - s[2]) * ey) / ll
        u = min(1.0, max(0.0, u))
        cx, cy = s[1] + u * ex - x, s[2] + u * ey - y
        if cx * cx + cy * cy > s[5] * s[5]:
            continue
        gi = np.int64(math.floor(x / s[7])) + np.int64(1 << 30)
        gj = np.int64(math.floor(y / s[7])) + np.int64(1 << 30)
        h = _mix(_mix(np.int64(s[8]), gi), gj)
        u1 = _unit(h)
        u2 = _unit(_mix(h, np.int64(1)))
        u3 = _unit(_mix(h, np.int64(2)))
        u4 = _unit(_mix(h, np.int64(3)))
        g1 = math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2) * s[6]
        g2 = math.sqrt(-2.0 * math.log(u3)) * math.cos(2.0 * math.pi * u4) * s[6]
        # two tangent directions of the normal
        if abs(nx) < 0.9:
            ax, ay, az = 1.0, 0.0, 0.0
        else:
            ax, ay, az = 0.0, 1.0, 0.0
        tx, ty, tz = ny * az - nz * ay, nz * ax - nx * az, nx * ay - ny * ax
        tn = math.sqrt(tx * tx + ty * ty + tz * tz)
        tx, ty, tz = tx / tn, ty / tn, tz / tn
        bx, by, bz = ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx
        nx2 = nx + math.tan(g1) * tx + math.tan(g2) * bx
        ny2 = ny + math.tan(g1) * ty + math.tan(g2) * by
        nz2 = nz + math.tan(g1) * tz + math.tan(g2) * bz
        nn = math.sqrt(nx2 * nx2 + ny2 * ny2 + nz2 * nz2)
        return nx2 / nn, ny2 / nn, nz2 / nn, i
    return nx, ny, nz, -1


@njit(cache=True, nogil=True)
def _fresnel_t(cosi, cost, n1, n2):
    rs = (n1 * cosi - n2 * cost) / (n1 * cosi + n2 * cost)
    rp = (n2 * cosi - n1 * cost) / (n2 * cosi + n1 * cost)
    return 1.0 - 0.5 * (rs * rs + rp * rp)


@njit(cache=True, nogil=True)
def trace(prims, feats, media, terms, scratches, frame, bc, br, prim_defect,
          ox, oy, oz, dx, dy, dz, fresnel, seed):
    """Trace one ray through the part.

    Returns ``(x, y, z, dx, dy, dz, power, status, hit_part, touched)`` with the
    last point where the medium changed (or the start point), the final
    direction, the power left (start 1), ``ESCAPED``/``ABSORBED``/``LOST``,
    whether the ray met a boundary of the part, and the bit of the first defect
    whose boundary acted on it (bit d for defect d, 0 for none; ``prim_defect``
    maps primitives to defects, -1 for none).

    ``fresnel``: 0 pure refraction; 1 refraction with the unpolarised Fresnel
    transmission as a power loss; 2 Fresnel reflection: at every refraction the
    ray reflects with probability R, else transmits (power kept, so the energy
    is right on average), drawn from a hash of ``seed`` and the event number so
    renders stay deterministic; 3 the reflected branch of the first refraction
    (power R), mode 1 after it — with mode 1 for the transmitted branch, the
    dark-field kernel splits every ray of sight at the part's first surface
    deterministically instead of sampling the split.
    """
    pw = 1.0
    hit = False
    touched = np.int64(0)
    # bounding sphere: rays that miss it pass straight
    qx, qy, qz = ox - bc[0], oy - bc[1], oz - bc[2]
    b = qx * dx + qy * dy + qz * dz
    c = qx * qx + qy * qy + qz * qz - br * br
    if c > 0.0 and (b > 0.0 or b * b - c < 0.0):
        return ox, oy, oz, dx, dy, dz, pw, ESCAPED, hit, touched
    med = _medium_at(prims, feats, media, terms, ox, oy, oz)
    n_prims = prims.shape[0]
    lx, ly, lz = ox, oy, oz  # last point where the medium changed
    for ev in range(MAX_EVENTS):
        if med < 0:
            # in the ambient air, outside the bounding sphere and leaving it: done
            qx, qy, qz = ox - bc[0], oy - bc[1], oz - bc[2]
            if qx * qx + qy * qy + qz * qz > br * br and qx * dx + qy * dy + qz * dz >= 0.0:
                return lx, ly, lz, dx, dy, dz, pw, ESCAPED, hit, touched
        best_t = np.inf
        best_i = -1
        for i in range(n_prims):
            t = _intersect(prims[i], feats, ox, oy, oz, dx, dy, dz, EPS_T)
            if t < best_t:
                best_t = t
                best_i = i
        if best_i < 0:
            return lx, ly, lz, dx, dy, dz, pw, ESCAPED, hit, touched
        if med >= 0 and media[med, 1] > 0.0:
            pw *= math.exp(-media[med, 1] * best_t)
        px, py, pz = ox + best_t * dx, oy + best_t * dy, oz + best_t * dz
        m2 = _medium_at(prims, feats, media, terms,
                        px + EPS_CLASS * dx, py + EPS_CLASS * dy, pz + EPS_CLASS * dz)
        ox, oy, oz = px, py, pz
        if m2 == med:
            continue
        hit = True
        lx, ly, lz = px, py, pz
        n1 = 1.0 if med < 0 else media[med, 0]
        n2 = 1.0 if m2 < 0 else media[m2, 0]
        dfi = prim_defect[best_i]
        # a defect counts where its boundary acts on the ray (not e.g. where a cut sphere
        # pokes out into the surrounding air); only the first defect a ray meets is kept,
        # so light scattered by one defect onto another does not blur the other's truth
        if dfi >= 0 and touched == 0:
            acts = n1 != n2 or (med >= 0 and media[med, 1] > 0.0)
            if m2 >= 0 and (media[m2, 1] > 0.0 or media[m2, 2] > 0.0):
                acts = True
            if acts:
                touched = np.int64(1) << np.int64(dfi)
        if m2 >= 0 and media[m2, 2] > 0.0:
            return lx, ly, lz, dx, dy, dz, 0.0, ABSORBED, hit, touched
        if n1 == n2:
            med = m2
            continue
        pr = prims[best_i]
        nx, ny, nz = _normal(pr, feats, px, py, pz)
        if pr[25] > 0.0:
            nx, ny, nz, si = _perturb(scratches, frame, int(pr[24]), int(pr[25]), px, py, pz,
                                      nx, ny, nz)
            if si >= 0 and touched == 0:
                touched = np.int64(1) << np.int64(scratches[si, 9])
        cosi = -(nx * dx + ny * dy + nz * dz)
        if cosi < 0.0:
            nx, ny, nz, cosi = -nx, -ny, -nz, -cosi
        eta = n1 / n2
        k = 1.0 - eta * eta * (1.0 - cosi * cosi)
        if k < 0.0:  # total internal reflection: stay in the medium
            dx, dy, dz = dx + 2.0 * cosi * nx, dy + 2.0 * cosi * ny, dz + 2.0 * cosi * nz
        else:
            cost = math.sqrt(k)
            reflect = False
            if fresnel == 1:
                pw *= _fresnel_t(cosi, cost, n1, n2)
            elif fresnel == 2:
                u = _unit(_mix(_mix(seed, np.int64(ev)), np.int64(0x5F3759DF)))
                reflect = u < 1.0 - _fresnel_t(cosi, cost, n1, n2)
            elif fresnel == 3:
                # the reflected branch of the first refraction (dark field): reflect it
                # with power R, then go on as mode 1 (later transmissions lose power)
                pw *= 1.0 - _fresnel_t(cosi, cost, n1, n2)
                reflect = True
                fresnel = 1
            if reflect:
                dx, dy, dz = dx + 2.0 * cosi * nx, dy + 2.0 * cosi * ny, dz + 2.0 * cosi * nz
            else:
                f = eta * cosi - cost
                dx, dy, dz = eta * dx + f * nx, eta * dy + f * ny, eta * dz + f * nz
                med = m2
        nd = math.sqrt(dx * dx + dy * dy + dz * dz)
        dx, dy, dz = dx / nd, dy / nd, dz / nd
    return lx, ly, lz, dx, dy, dz, 0.0, LOST, hit, touched


@njit(cache=True, nogil=True)
def _sunflower(i, n):
    """Point i of n on the unit disk (Vogel spiral): deterministic and even."""
    if n == 1:
        return 0.0, 0.0
    r = math.sqrt((i + 0.5) / n)
    a = i * 2.399963229728653
    return r * math.cos(a), r * math.sin(a)


@njit(cache=True, nogil=True)
def _spot_share(lo, hi, c, spot):
    """Share of a Gaussian spot (centre ``c``, σ ``spot``, in bins) between ``lo`` and ``hi``."""
    s = 1.0 / (spot * math.sqrt(2.0))
    return 0.5 * (math.erf((hi - c) * s) - math.erf((lo - c) * s))


@njit(cache=True, nogil=True)
def _spot_add(dm, m, n, p, fx, fy, spot, J, K):
    """Add power ``p`` of a ray landing at continuous bin coordinates (``fy``, ``fx``) as a
    separable Gaussian spot; bins beyond 5 σ get nothing (share < 3e-7)."""
    reach = 5.0 * spot
    # int() truncates towards zero: one bin more on each side covers negative coordinates
    j0 = max(0, int(fy - reach) - 1)
    j1 = min(J, int(fy + reach) + 2)
    k0 = max(0, int(fx - reach) - 1)
    k1 = min(K, int(fx + reach) + 2)
    for j in range(j0, j1):
        wy = _spot_share(j, j + 1.0, fy, spot)
        for k in range(k0, k1):
            dm[m, n, j, k] += p * wy * _spot_share(k, k + 1.0, fx, spot)


@njit(cache=True, nogil=True, parallel=True)
def scanner_kernel(prims, feats, media, terms, scratches, frame, bc, br, prim_defect,
                   xs, ys, m0, z0, beam_r, rays, tmax, J, K, fresnel, spot):
    """Deflection map of parallel beams along +z; see :func:`sim.render.render_scanner`.

    ``ys`` holds lines ``m0 ...`` of the field (the offset keeps ray seeds global).
    ``spot`` > 0: each ray's power lands as a Gaussian spot of σ = ``spot`` bins, split
    over the bins by the spot's share in each (:func:`_spot_share`; power beyond the
    outer bins is lost); 0: the ray's own bin. Intensity and PSD means are those of the
    rays inside the detector's range either way (the PSD is its own sensor).
    """
    M = ys.shape[0]
    N = xs.shape[0]
    dm = np.zeros((M, N, J, K), np.float32)
    wsum = np.zeros((M, N, 2), np.float64)
    inten = np.zeros((M, N), np.float64)
    hits = np.zeros((M, N), np.float64)
    touched = np.zeros((M, N), np.int64)
    w = 1.0 / rays
    for idx in prange(M * N):
        m = idx // N
        n = idx - m * N
        acc_i = 0.0
        acc_x = 0.0
        acc_y = 0.0
        nh = 0
        tb = np.int64(0)
        for r in range(rays):
            u, v = _sunflower(r, rays)
            res = trace(prims, feats, media, terms, scratches, frame, bc, br, prim_defect,
                        xs[n] + beam_r * u, ys[m] + beam_r * v, z0, 0.0, 0.0, 1.0, fresnel,
                        np.int64(((m0 + m) * N + n) * rays + r))
            if res[8]:
                nh += 1
            tb |= res[9]
            if res[7] != 0 or res[5] <= 0.0:
                continue
            tx = res[3] / res[5]
            ty = res[4] / res[5]
            if spot > 0.0:
                _spot_add(dm, m, n, res[6] * w, (tx + tmax) / (2.0 * tmax) * K,
                          (ty + tmax) / (2.0 * tmax) * J, spot, J, K)
            if abs(tx) > tmax or abs(ty) > tmax:
                continue
            k = int((tx + tmax) / (2.0 * tmax) * K)
            j = int((ty + tmax) / (2.0 * tmax) * J)
            k = min(max(k, 0), K - 1)
            j = min(max(j, 0), J - 1)
            p = res[6] * w
            if spot <= 0.0:
                dm[m, n, j, k] += p
            acc_i += p
            acc_x += p * tx
            acc_y += p * ty
        inten[m, n] = acc_i
        wsum[m, n, 0] = acc_x
        wsum[m, n, 1] = acc_y
        hits[m, n] = nh / rays
        touched[m, n] = tb
    return dm, wsum, inten, hits, touched


@njit(cache=True, nogil=True, parallel=True)
def object_plane_kernel(prims, feats, media, terms, scratches, frame, bc, br, prim_defect,
                        x0, y0, cw, ch, M, N, m0, m1, z0, zf, rays, tmax, J, K, fresnel):
    """Per-ray results of a collimated flood, for the 4f light-field camera.

    Input rows ``m0 <= m < m1`` of the M×N cells. Returns per ray: input cell,
    output cell (-1: lost), bin (-1: outside the detector), power, tangents,
    whether it met the part, defect bits.
    """
    total = (m1 - m0) * N * rays
    cell_in = np.empty(total, np.int64)
    cell_out = np.full(total, -1, np.int64)
    bins = np.full(total, -1, np.int64)
    pw = np.zeros(total, np.float64)
    tan = np.zeros((total, 2), np.float64)
    hit = np.zeros(total, np.bool_)
    touched = np.zeros(total, np.int64)
    side = max(1, int(math.sqrt(rays)))
    for loc in prange((m1 - m0) * N):
        m = m0 + loc // N
        n = loc - (m - m0) * N
        idx = m * N + n
        for r in range(rays):
            q = loc * rays + r
            cell_in[q] = idx
            if rays == side * side:  # regular sub-grid
                fu = ((r % side) + 0.5) / side
                fv = ((r // side) + 0.5) / side
            else:  # R2 low-discrepancy sequence
                fu = (0.5 + r * 0.7548776662466927) % 1.0
                fv = (0.5 + r * 0.5698402909980532) % 1.0
            res = trace(prims, feats, media, terms, scratches, frame, bc, br, prim_defect,
                        x0 + (n + fu) * cw, y0 + (m + fv) * ch, z0, 0.0, 0.0, 1.0, fresnel,
                        np.int64(idx * rays + r))
            hit[q] = res[8]
            touched[q] = res[9]
            if res[7] != 0 or res[5] <= 0.0:
                continue
            tx = res[3] / res[5]
            ty = res[4] / res[5]
            # the 4f camera images the plane of focus: propagate back (virtually) to it
            xf = res[0] + (zf - res[2]) * tx
            yf = res[1] + (zf - res[2]) * ty
            nn = math.floor((xf - x0) / cw)
            mm = math.floor((yf - y0) / ch)
            if nn < 0 or nn >= N or mm < 0 or mm >= M:
                continue
            cell_out[q] = mm * N + nn
            pw[q] = res[6] / rays
            tan[q, 0] = tx
            tan[q, 1] = ty
            if abs(tx) <= tmax and abs(ty) <= tmax:
                k = min(max(int((tx + tmax) / (2.0 * tmax) * K), 0), K - 1)
                j = min(max(int((ty + tmax) / (2.0 * tmax) * J), 0), J - 1)
                bins[q] = j * K + k
    return cell_in, cell_out, bins, pw, tan, hit, touched


@njit(cache=True, nogil=True)
def _emit(em, ox, oy, oz, dx, dy, dz):
    """Emitter pixel and weight for a back-traced ray leaving the part (dz < 0)."""
    if dz >= 0.0:
        return -1, 0.0
    kind = em[0]
    if kind <= 2.0:
        # plane emitters at z = em[1]; angle cut cos(cone) in em[2]
        if -dz < em[2]:
            return -1, 0.0
        t = (em[1] - oz) / dz
        if t < 0.0:  # the ray left the part beyond the emitter plane
            return -1, 0.0
        x = ox + t * dx
        y = oy + t * dy
        if kind < 2.0:
            if abs(x) > em[3] or abs(y) > em[4]:
                return -1, 0.0
            return 0, 1.0
        col = math.floor((x - em[5]) / em[7])
        row = math.floor((y - em[6]) / em[7])
        if col < 0 or col >= int(em[9]) or row < 0 or row >= int(em[8]):
            return -1, 0.0
        return row * int(em[9]) + col, 1.0
    # lenslet emitters (schlieren collimator, light-field generator): frame em[1:13]
    qx, qy, qz = ox - em[1], oy - em[2], oz - em[3]
    lx = em[4] * qx + em[5] * qy + em[6] * qz
    ly = em[7] * qx + em[8] * qy + em[9] * qz
    lz = em[10] * qx + em[11] * qy + em[12] * qz
    ldx = em[4] * dx + em[5] * dy + em[6] * dz
    ldy = em[7] * dx + em[8] * dy + em[9] * dz
    ldz = em[10] * dx + em[11] * dy + em[12] * dz
    if ldz >= 0.0:
        return -1, 0.0
    t = -lz / ldz
    if t < 0.0:
        return -1, 0.0
    x = lx + t * ldx
    y = ly + t * ldy
    pitch, lens_r, f = em[13], em[14], em[15]
    rows, cols = int(em[16]), int(em[17])
    cr, sr = em[18], em[19]
    # array coordinates (array rotated by the angle with cos cr, sin sr)
    ax = cr * x + sr * y
    ay = -sr * x + cr * y
    jc = math.floor(ax / pitch + cols / 2.0)
    ic = math.floor(ay / pitch + rows / 2.0)
    if jc < 0 or jc >= cols or ic < 0 or ic >= rows:
        return -1, 0.0
    cax = (jc + 0.5 - cols / 2.0) * pitch
    cay = (ic + 0.5 - rows / 2.0) * pitch
    if lens_r > 0.0 and (ax - cax) ** 2 + (ay - cay) ** 2 > lens_r * lens_r:
        return -1, 0.0  # dead zone between round lenses
    # point on the display: from the lens centre along the ray direction (5.2.2.3)
    s = f / (-ldz)
    bax = cax + s * (cr * ldx + sr * ldy)
    bay = cay + s * (-sr * ldx + cr * ldy)
    w = 1.0
    # light from outside the lens's own projection on the display is crosstalk (3.4)
    if lens_r > 0.0:
        outside = (bax - cax) ** 2 + (bay - cay) ** 2 > lens_r * lens_r
    else:
        outside = abs(bax - cax) > 0.5 * pitch or abs(bay - cay) > 0.5 * pitch
    if outside:
        w = em[25]  # crosstalk through a neighbouring cell
        if w <= 0.0:
            return -1, 0.0
    bx = cr * bax - sr * bay
    by = sr * bax + cr * bay
    col = math.floor((bx - em[22]) / em[24])
    row = math.floor((by - em[23]) / em[24])
    if col < 0 or col >= int(em[21]) or row < 0 or row >= int(em[20]):
        return -1, 0.0
    return row * int(em[21]) + col, w


@njit(cache=True, nogil=True)
def _pixel_phases(p):
    """Per-pixel rotation of the 4-D low-discrepancy sequence of camera pixel ``p``
    (deterministic): the four phases the pixel's rays of sight start from."""
    h = _mix(np.int64(p), np.int64(977))
    return (_unit(h), _unit(_mix(h, np.int64(1))),
            _unit(_mix(h, np.int64(2))), _unit(_mix(h, np.int64(3))))


@njit(cache=True, nogil=True)
def _sight_ray(r1, r2, r3, r4, s, m, n, x0, y0, pitch, tan_acc, z_start):
    """Ray of sight ``s`` of camera pixel (m, n): through a point of the pixel at z = 0,
    inside the telecentric acceptance cone ``tan_acc``, travelling towards the source
    (-z), started at ``z_start``. Returns (ox, oy, oz, dx, dy, dz)."""
    u1 = (r1 + s * 0.8566748838545029) % 1.0
    u2 = (r2 + s * 0.7338918566271260) % 1.0
    u3 = (r3 + s * 0.6287067210378086) % 1.0
    u4 = (r4 + s * 0.5385972572236101) % 1.0
    xp = x0 + (n + u1) * pitch
    yp = y0 + (m + u2) * pitch
    rr = tan_acc * math.sqrt(u3)
    a = 2.0 * math.pi * u4
    tx, ty = rr * math.cos(a), rr * math.sin(a)
    nd = math.sqrt(tx * tx + ty * ty + 1.0)
    return xp - tx * z_start, yp - ty * z_start, z_start, tx / nd, ty / nd, -1.0 / nd


@njit(cache=True, nogil=True, parallel=True)
def camera_kernel(prims, feats, media, terms, scratches, frame, bc, br, prim_defect,
                  H, W, m0, m1, pitch, tan_acc, z_start, spp, em, fresnel):
    """Back-trace the rays of sight of camera rows ``m0 <= m < m1`` to the emitter.

    Returns emitter pixel ((m1 - m0)*W, spp) int64 (-1: none), weight float32, the
    per-pixel fraction of rays that met the part and per-pixel defect bits.
    """
    P = (m1 - m0) * W
    idx_out = np.full((P, spp), -1, np.int64)
    w_out = np.zeros((P, spp), np.float32)
    hits = np.zeros(P, np.float64)
    touched = np.zeros(P, np.int64)
    x0 = -W * pitch / 2.0
    y0 = -H * pitch / 2.0
    for loc in prange(P):
        m = m0 + loc // W
        n = loc - (m - m0) * W
        p = m * W + n
        r1, r2, r3, r4 = _pixel_phases(p)
        nh = 0
        tb = np.int64(0)
        for s in range(spp):
            ox, oy, oz, dx, dy, dz = _sight_ray(r1, r2, r3, r4, s, m, n, x0, y0, pitch,
                                                tan_acc, z_start)
            res = trace(prims, feats, media, terms, scratches, frame, bc, br, prim_defect,
                        ox, oy, oz, dx, dy, dz, fresnel, np.int64(p * spp + s))
            if res[8]:
                nh += 1
            tb |= res[9]
            if res[7] != 0:
                continue
            e, wt = _emit(em, res[0], res[1], res[2], res[3], res[4], res[5])
            if e >= 0:
                idx_out[loc, s] = e
                w_out[loc, s] = np.float32(wt * res[6] / spp)
        hits[loc] = nh / spp
        touched[loc] = tb
    return idx_out, w_out, hits, touched


@njit(cache=True, nogil=True, parallel=True)
def inside_points(prims, feats, terms, pts):
    """bool (P,): whether each point satisfies all of ``terms``."""
    out = np.zeros(pts.shape[0], np.bool_)
    for i in prange(pts.shape[0]):
        out[i] = _terms_hold(prims, feats, terms, 0, terms.shape[0],
                             pts[i, 0], pts[i, 1], pts[i, 2])
    return out


@njit(cache=True, nogil=True)
def _source_lobe(src, ox, oy, oz, dx, dy, dz):
    """Weight (0..1) of a small source seen along (dx, dy, dz) from (ox, oy, oz).

    ``src`` = (x, y, z, radius_mm): a diffuse disk facing the part, of angular
    radius a = atan(radius / distance); full weight inside a, a smooth
    (smoothstep) edge out to 1.5 a, so that a transport estimated from a finite
    number of rays of sight is smooth, and nothing beyond.
    """
    vx, vy, vz = src[0] - ox, src[1] - oy, src[2] - oz
    r = math.sqrt(vx * vx + vy * vy + vz * vz)
    c = (vx * dx + vy * dy + vz * dz) / r
    if c <= 0.0:
        return 0.0
    q = math.acos(min(1.0, c)) / math.atan(src[3] / r)
    if q <= 1.0:
        return 1.0
    if q >= 1.5:
        return 0.0
    u = (1.5 - q) / 0.5
    return u * u * (3.0 - 2.0 * u)


@njit(cache=True, nogil=True, parallel=True)
def darkfield_kernel(prims, feats, media, terms, scratches, frame, bc, br, prim_defect,
                     H, W, pitch, tan_acc, z_start, spp, sources, albedo, defect_z, g_hg,
                     scatter_gain):
    """Dark-field transport (H*W, C): C small sources anywhere around the part.

    Per ray of sight (back-traced from the telecentric camera): the branch
    reflected at the part's first surface (power R, Fresnel) and the
    transmitted branch (Fresnel losses) are both traced to where they leave
    the part, in any direction (camera side included), and weighted by each
    source's lobe (:func:`_source_lobe`). A ray whose path met a defect also
    picks up light the defect scatters: ``albedo[d]`` x the source's solid
    angle (radius / distance)^2 at the scattering point (on the ray of sight at
    the defect's depth ``defect_z[d]``) x a Henyey-Greenstein phase with
    asymmetry ``g_hg``, relative to isotropic, between the source's light and
    the direction to the camera. Returns the dense (H*W, C) float32 matrix,
    the per-pixel share of rays meeting the part and per-pixel defect bits.
    """
    P = H * W
    C = sources.shape[0]
    t_out = np.zeros((P, C), np.float32)
    hits = np.zeros(P, np.float64)
    touched = np.zeros(P, np.int64)
    x0 = -W * pitch / 2.0
    y0 = -H * pitch / 2.0
    g2 = g_hg * g_hg
    for p in prange(P):
        m = p // W
        n = p - m * W
        r1, r2, r3, r4 = _pixel_phases(p)
        acc = np.zeros(C, np.float64)
        nh = 0
        tb = np.int64(0)
        for s in range(spp):
            ox, oy, oz, dx, dy, dz = _sight_ray(r1, r2, r3, r4, s, m, n, x0, y0, pitch,
                                                tan_acc, z_start)
            seed = np.int64(p * spp + s)
            bits = np.int64(0)
            for branch in range(2):
                mode = 1 if branch == 0 else 3
                res = trace(prims, feats, media, terms, scratches, frame, bc, br, prim_defect,
                            ox, oy, oz, dx, dy, dz, mode, seed)
                if branch == 0 and res[8]:
                    nh += 1
                bits |= res[9]
                if res[7] != 0 or res[6] <= 0.0:
                    continue
                for c in range(C):
                    wgt = _source_lobe(sources[c], res[0], res[1], res[2], res[3], res[4],
                                       res[5])
                    if wgt > 0.0:
                        acc[c] += wgt * res[6]
            tb |= bits
            if bits != 0 and scatter_gain > 0.0:
                d = 0
                while (bits >> np.int64(d)) & 1 == 0:
                    d += 1
                if albedo[d] > 0.0:
                    # scattering point on the ray of sight at the defect's depth
                    tz = (defect_z[d] - oz) / dz
                    px, py, pz = ox + tz * dx, oy + tz * dy, defect_z[d]
                    for c in range(C):
                        vx, vy, vz = px - sources[c, 0], py - sources[c, 1], pz - sources[c, 2]
                        r = math.sqrt(vx * vx + vy * vy + vz * vz)
                        mu = vz / r  # light travelling from the source, scattered to +z
                        hg = (1.0 - g2) / (1.0 + g2 - 2.0 * g_hg * mu) ** 1.5
                        sa = (sources[c, 3] / r) ** 2
                        acc[c] += scatter_gain * albedo[d] * sa * hg
        for c in range(C):
            t_out[p, c] = np.float32(acc[c] / spp)
        hits[p] = nh / spp
        touched[p] = tb
    return t_out, hits, touched

"""Processing-core benchmark: CMD per pair and per map, EMD, PSD (thesis App. A.2, Sec. 6.1-6.2).

``run(quick)`` measures, in one process and on the same data for every
compared implementation:

a) per-pair CMD for n = 10^2 ... 100^2 bins (Table A.1): naive Eq. 6.13,
   faithful fastCMD (Alg. 6.1/6.2, numba) and ours, with fitted exponents;
b) the whole-map CMD gradient at the thesis's three sizes, ours against the
   faithful fastCMD applied per pair (numba, parallel over rows), and our
   peak extra memory;
c) EMD per 9 x 9 pair against POT's ``ot.emd2`` on the dense L1 cost matrix,
   and the whole-map EMD gradient at two thesis sizes, each beside the old
   (successive-shortest-path) kernel, which is kept as
   ``pipeline._emd_kernels_reference``;
d) the PSD Jacobian Frobenius norm at 1000 x 1397.

``python -m bench.bench_pipeline --emd [--full]`` prints table c) alone (its maps
have their own seed, so it times the same data as the whole run).

Times are best-of-several (the machine may be shared; the minimum is the
least disturbed run); speed-ups are medians of back-to-back pairs of runs.
Quick mode skips the naive CMD above 60^2 bins (it alone takes ~10 s more)
and times the whole-map EMD on 64 full-width rows, scaled to the map;
everything else runs at the thesis's sizes. Data are uniform random
histograms (float32 maps): CMD's cost does not depend on the data, and for
the EMD they are a hard case (many sources and sinks).
"""

from __future__ import annotations

import os
import time
import tracemalloc

import numba
import numpy as np
import ot

from pipeline import _emd_kernels, _emd_kernels_reference, distances
from pipeline.gradient import deflection_gradient
from pipeline.psd import jacobian_frobenius

# Table A.1 (ms): n -> (naive, fastCMD), C#, one core of an i7-3770.
_TABLE_A1 = {
    10: (7.2, 0.23),
    20: (183.5, 0.75),
    30: (1311, 2.13),
    40: (5279, 4.96),
    50: (16145, 9.7),
    60: (49379, 16.29),
    70: (105820, 25.7),
    80: (201940, 38.35),
    90: (375010, 54.6),
    100: (634180, 75.1),
}
# Sec. 6.1.3: processing time of the whole map (s): (CMD, EMD); None = not given.
_THESIS_MAPS = {
    "4f camera 555x555x9x9": ((555, 555, 9, 9), 10.5, 10.5),
    "schlieren gob 1210x1210x9x9": ((1210, 1210, 9, 9), 50.0, 61.0),
    "scanner headlamp 1000x1397x3x3": ((1000, 1397, 3, 3), 2.6, 10.5),
}


def _time(fn, *, repeat: int, min_time: float = 0.05) -> float:
    """Best-of-``repeat`` seconds per call; short calls are looped to ``min_time``."""
    fn()
    t0 = time.perf_counter()
    fn()
    single = time.perf_counter() - t0
    number = max(1, int(min_time / max(single, 1e-9)))
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def _once(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _paired(ours, other, *, rounds: int, inner: int) -> tuple[float, float, float]:
    """Time two implementations in alternation against a shared machine.

    Each round takes the best of ``inner`` calls of ``ours`` and one call of
    ``other`` back to back, so both see the same background load. Returns the
    best times of each and the median per-round ratio other / ours.
    """
    ours()
    best_o, best_x, ratios = float("inf"), float("inf"), []
    for _ in range(rounds):
        t_o = min(_once(ours) for _ in range(inner))
        t_x = _once(other)
        best_o, best_x = min(best_o, t_o), min(best_x, t_x)
        ratios.append(t_x / t_o)
    return best_o, best_x, float(np.median(ratios))


def _fit_exponent(ns: list[int], ts: list[float]) -> float:
    # t ~ c * n^p with n = number of bins; fit on the sizes where the call
    # overhead is negligible (n >= 30^2).
    pts = [(s * s, t) for s, t in zip(ns, ts, strict=True) if s >= 30]
    if len(pts) < 2:
        return float("nan")
    x = np.log([p[0] for p in pts])
    y = np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])


def _per_pair_cmd(quick: bool) -> str:
    rng = np.random.default_rng(0)
    sizes = list(_TABLE_A1)
    naive_max = 60 if quick else 100
    rows = []
    naive_ns, naive_ts, fast_ts, ours_ts = [], [], [], []
    for s in sizes:
        f, h = rng.random((s, s)), rng.random((s, s))
        ours = _time(lambda f=f, h=h: distances.cmd(f, h), repeat=9)
        fast = _time(lambda f=f, h=h: distances.fastcmd(f, h), repeat=5)
        naive = None
        if s <= naive_max:
            naive = _time(lambda f=f, h=h: distances.cmd_reference(f, h), repeat=1 if s > 40 else 3)
            naive_ns.append(s)
            naive_ts.append(naive)
            ref = distances.cmd_reference(f, h)
            assert abs(distances.cmd(f, h) - ref) <= 1e-9 * ref
        fast_ts.append(fast)
        ours_ts.append(ours)
        t_naive, t_fast = _TABLE_A1[s]
        naive_ms = f"{naive * 1e3:.3g}" if naive is not None else "(full mode)"
        rows.append(
            f"| {s}² | {naive_ms} | {t_naive:g} | {fast * 1e3:.3g} | {t_fast:g} | "
            f"{ours * 1e3:.3g} | {fast / ours:.1f}× |"
        )
    rows.append(
        f"| fitted exponent (n ≥ 30²) | {_fit_exponent(naive_ns, naive_ts):.2f} | 2.5 | "
        f"{_fit_exponent(sizes, fast_ts):.2f} | 1.5 | {_fit_exponent(sizes, ours_ts):.2f} | |"
    )
    head = (
        "**a) CMD per pair (Table A.1)**, ms per call, n = bins (target: ours ≤ 7.5 ms at 100²)\n\n"
        "| n | naive | thesis naive | fastCMD (Alg. 6.1) | thesis fastCMD | ours | "
        "ours vs fastCMD |\n|---|---|---|---|---|---|---|"
    )
    return head + "\n" + "\n".join(rows)


def _lens_like_map(shape: tuple[int, int, int, int], rng) -> np.ndarray:
    """Deflection map of a smooth part: a spot per position whose centre drifts."""
    M, N, J, K = shape
    out = np.empty(shape, np.float32)
    j = np.arange(J, dtype=np.float32)[:, None]
    k = np.arange(K, dtype=np.float32)[None, :]
    sigma2 = np.float32(2 * 0.6**2)
    cols = np.linspace(-1, 1, N, dtype=np.float32)
    for m in range(M):
        row = np.float32(2 * m / max(M - 1, 1) - 1)
        cj = (J - 1) / 2 + (J / 3) * row * np.abs(row)
        ck = (K - 1) / 2 + (K / 3) * cols * np.abs(cols)
        spot = np.exp(
            -((j - cj) ** 2)[None] / sigma2 - ((k[None] - ck[:, None, None]) ** 2) / sigma2
        )
        out[m] = spot + 2e-3 * rng.random((N, J, K), dtype=np.float32)
    return out


# Quick mode times the EMD map gradient on this many rows (full width) and
# scales to the whole map: the cost per row is uniform for these maps.
_EMD_QUICK_ROWS = 64


# The old kernel (successive shortest paths, ``pipeline._emd_kernels_reference``)
# is timed beside ours on this many full-width rows in either mode, scaled to
# the map (it takes ~25 s for the whole 555² map on an idle machine).
_EMD_OLD_ROWS = 64


def _old_emd_gradient(a: np.ndarray) -> np.ndarray:
    out = np.zeros(a.shape[:2], np.float32)
    _emd_kernels_reference.emd_gradient(a, out)
    return out


def _best_of(fn) -> float:
    """Best of 2 runs, or of 7 when one takes under 0.1 s (a short band scaled to the
    map would otherwise magnify any scheduling hiccup of a shared machine)."""
    first = _once(fn)
    return min([first] + [_once(fn) for _ in range(1 if first > 0.1 else 6)])


def _emd_map_time(a: np.ndarray, quick: bool) -> tuple[float, float, float]:
    """(ours, old kernel, max relative difference on the old kernel's band), s for the map."""
    rows = a.shape[0] - 2
    band = a[: min(rows, _EMD_OLD_ROWS) + 2]
    old = _best_of(lambda: _old_emd_gradient(band)) * rows / (band.shape[0] - 2)
    ref = _old_emd_gradient(band)
    got = deflection_gradient(band, distance="emd")
    err = float(np.max(np.abs(got - ref)) / max(float(np.max(ref)), 1e-300))
    if quick and rows > _EMD_QUICK_ROWS:
        band = a[: _EMD_QUICK_ROWS + 2]
        best = _best_of(lambda: deflection_gradient(band, distance="emd"))
        return best * rows / _EMD_QUICK_ROWS, old, err
    return _once(lambda: deflection_gradient(a, distance="emd")), old, err


def _peak_extra_mb(fn) -> float:
    tracemalloc.start()
    tracemalloc.reset_peak()
    base = tracemalloc.get_traced_memory()[0]
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return (peak - base) / 2**20


def _maps(quick: bool) -> str:
    rng = np.random.default_rng(0)
    cmd_rows = []
    deflection_gradient(rng.random((4, 4, 9, 9), dtype=np.float32))  # warm caches
    for name, (shape, t_cmd, _t_emd) in _THESIS_MAPS.items():
        a = rng.random(shape, dtype=np.float32)
        base = deflection_gradient(a, cmd_method="fastcmd")
        ours, fast, ratio = _paired(
            lambda a=a: deflection_gradient(a),
            lambda a=a: deflection_gradient(a, cmd_method="fastcmd"),
            rounds=3,
            inner=3,
        )
        got = deflection_gradient(a)
        err = float(np.max(np.abs(got - base)) / np.max(base))
        mem = _peak_extra_mb(lambda a=a: deflection_gradient(a))
        cmd_rows.append(
            f"| {name} | {ours:.3f} | {fast:.2f} | {ratio:.0f}× | {t_cmd:g} | "
            f"{mem:.0f} / {a.nbytes / 2**20:.0f} | {err:.1e} |"
        )
        del a
    return (
        "**b) Whole-map CMD gradient** (Eq. 6.4), s (best of 9); float32 maps; fastCMD = Alg. "
        "6.1 per neighbour pair, numba, parallel over rows, same data, speed-up = median of 3 "
        "back-to-back pairs (targets: gob ≤ 1.0 s and ≥ 10× "
        "fastCMD, 555² ≤ 0.3 s, headlamp ≤ 0.2 s)\n\n"
        "| map | ours | fastCMD | speed-up | thesis (C#) | peak extra / input MiB | "
        "max rel. diff |\n|---|---|---|---|---|---|---|\n" + "\n".join(cmd_rows)
    )


def _emd_maps(quick: bool) -> str:
    """Rows of the whole-map EMD table: the thesis maps but the gob (its own seeded data,
    so ``run_emd`` alone times the same maps as ``run``)."""
    rng = np.random.default_rng(28)
    for bins in (3, 9):
        warm = rng.random((4, 4, bins, bins), dtype=np.float32)
        deflection_gradient(warm, distance="emd")
        _old_emd_gradient(warm)
    emd_rows = []
    for name, (shape, _t_cmd, t_emd) in _THESIS_MAPS.items():
        if "gob" in name:
            continue
        load = os.getloadavg()[0]
        a = rng.random(shape, dtype=np.float32)
        new_r, old_r, err_r = _emd_map_time(a, quick)
        del a
        a = _lens_like_map(shape, rng)
        new_l, old_l, err_l = _emd_map_time(a, quick)
        del a
        emd_rows.append(
            f"| {name} | {new_r:.2f} | {old_r:.2f} | {new_l:.2f} | {old_l:.2f} | {t_emd:g} | "
            f"{max(err_r, err_l):.1e} | {load:.1f} / {os.getloadavg()[0]:.1f} |"
        )
    return "\n".join(emd_rows)


def _emd_pairs(emd_map_rows: str, quick: bool) -> str:
    rng = np.random.default_rng(0)
    j, k = np.mgrid[0:9, 0:9]
    pos = np.stack([j.ravel(), k.ravel()], 1)
    cost = np.abs(pos[:, None, :] - pos[None, :, :]).sum(-1).astype(np.float64)
    rows = []
    for label, power in (("uniform random", 1), ("peaky (random^8)", 8)):
        pairs = [(rng.random((9, 9)) ** power, rng.random((9, 9)) ** power) for _ in range(200)]
        norm = [(f.ravel() / f.sum(), h.ravel() / h.sum()) for f, h in pairs]

        def ours(pairs=pairs):
            for f, h in pairs:
                distances.emd(f, h)

        def old(pairs=pairs):
            for f, h in pairs:
                _emd_kernels_reference.emd_pair(f, h)

        fs = np.stack([f for f, _ in pairs])
        hs = np.stack([h for _, h in pairs])
        batch_out = np.empty(len(pairs))

        def batch(fs=fs, hs=hs, out=batch_out):
            _emd_kernels.emd_batch(fs, hs, out)

        def pot(norm=norm):
            for f, h in norm:
                ot.emd2(f, h, cost)

        t_ours, t_pot, ratio = _paired(ours, pot, rounds=7, inner=1)
        t_old = _time(old, repeat=5, min_time=0.0)
        t_batch, _, ratio_batch = _paired(batch, pot, rounds=7, inner=3)
        t_ours /= len(pairs)
        t_pot /= len(pairs)
        t_old /= len(pairs)
        t_batch /= len(pairs)
        diff = max(
            abs(distances.emd(f, h) - ot.emd2(fn, hn, cost))
            for (f, h), (fn, hn) in zip(pairs[:50], norm[:50], strict=True)
        )
        batch(fs, hs, batch_out)
        diff = max(diff, float(np.max(np.abs(batch_out - [distances.emd(f, h) for f, h in pairs]))))
        rows.append(
            f"| {label} | {t_ours * 1e6:.1f} | {t_batch * 1e6:.1f} | {t_old * 1e6:.1f} | "
            f"{t_pot * 1e6:.1f} | {ratio:.1f}× | {ratio_batch:.1f}× | {diff:.1e} |"
        )
    return (
        "**c) EMD (L1 ground distance)** per 9×9 pair, µs per call incl. validation (200 "
        "pairs, best of 7; speed-up = median of 7 back-to-back pairs); POT timed on "
        "pre-normalised inputs; old kernel = the successive-shortest-path solver before "
        "issue 28, its kernel called directly (no Python validation), best of 5; ours, "
        "kernel = the 200 pairs in one compiled call (`_emd_kernels.emd_batch`: no Python "
        "call or validation per pair), its speed-up likewise a median of 7 back-to-back pairs "
        "(target ≥ 30× faster than `ot.emd2`)\n\n"
        "| histograms | ours | ours, kernel | old kernel | ot.emd2 | speed-up | "
        "speed-up, kernel | max abs diff |\n"
        "|---|---|---|---|---|---|---|---|\n"
        + "\n".join(rows)
        + "\n\nWhole-map EMD gradient, s: uniform random histograms (a hard case) and a "
        "lens-like map (one Gaussian spot per position, drifting smoothly, plus a noise floor)"
        + (
            f"; quick mode: timed on {_EMD_QUICK_ROWS} full-width rows, scaled to the map"
            if quick
            else ""
        )
        + f"; the old kernel (successive shortest paths) is timed on {_EMD_OLD_ROWS} "
        "full-width rows of the same maps and scaled to the map; max rel. diff = ours vs the "
        "old kernel on those rows, relative to its maximum; load = 1-min load average before "
        "/ after the row (targets: 4f ≤ 3.5 s, headlamp ≤ 1 s)"
        + "\n\n| map | ours, random | old, random | ours, lens-like | old, lens-like | "
        "thesis (Tree-EMD, C++) | max rel. diff | load |\n"
        "|---|---|---|---|---|---|---|---|\n" + emd_map_rows
    )


def _psd() -> str:
    rng = np.random.default_rng(0)
    w = rng.normal(0.0, 0.05, (1000, 1397, 2)).astype(np.float32)
    t = _time(lambda: jacobian_frobenius(w), repeat=30, min_time=0.0)
    return (
        "**d) PSD Jacobian Frobenius norm** (Eq. 6.21-6.25), 1000×1397, float32 "
        "(target ≤ 20 ms)\n\n| ours (ms) | thesis (ms) |\n|---|---|\n"
        f"| {t * 1e3:.1f} | 54 |"
    )


def run(quick: bool) -> str:
    # The machine may be shared: record its load so a reader can judge the
    # absolute numbers (ratios are measured side by side in this one run).
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    parts = [_per_pair_cmd(quick), _maps(quick), _emd_pairs(_emd_maps(quick), quick), _psd()]
    parts.append(_footer(load0, t0, quick))
    return "\n\n".join(parts)


def _footer(load0: float, t0: float, quick: bool) -> str:
    return (
        f"_{os.cpu_count()} CPUs, numba threads {numba.get_num_threads()}; 1-min load average "
        f"{load0:.1f} at start, {os.getloadavg()[0]:.1f} at end; "
        f"{time.perf_counter() - t0:.0f} s in all ({'quick' if quick else 'full'} mode)._"
    )


def run_emd(quick: bool) -> str:
    """Table c) alone (EMD per pair and whole maps, beside the old kernel and POT):
    ``python -m bench.bench_pipeline --emd [--full]``."""
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    return _emd_pairs(_emd_maps(quick), quick) + "\n\n" + _footer(load0, t0, quick)


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(prog="python -m bench.bench_pipeline", description=__doc__)
    parser.add_argument("--full", action="store_true", help="full sizes instead of quick mode")
    parser.add_argument("--emd", action="store_true", help="only table c), the EMD")
    args = parser.parse_args()
    print((run_emd if args.emd else run)(quick=not args.full), flush=True)

"""Image-fusion benchmark (thesis Sec. 6.3.4: one fusion 0.664 s ± 0.007 s).

``run(quick)`` times, at the thesis's C = 20 channels and 1024 x 1024 pixels:

a) one fusion of a part's image with taught weights (what runs per part),
   for a uint16 image as the camera gives it and a float32 one, for the
   noise-based selective (Eq. 6.34) and the SNR-weighted (Eq. 6.39) fusion
   (both are one weighted sum once taught: the same kernel, timed on each's
   own weights), against a plain numpy evaluation of Eq. 6.39 side by side;
b) the teach-time steps once each: learning mu_hat from N = 3 good parts
   (Eq. 6.32 with outlier rejection), the indicator (6.33), the SNR at a
   16 x 16 grid of supports and its interpolation (6.35-6.38), the weights.

Times are best-of-several (the machine may be shared; the minimum is the
least disturbed run); the numpy ratio is the median of back-to-back pairs.
Quick mode runs fewer repeats; the sizes are the thesis's in both modes.
"""

from __future__ import annotations

import os
import time

import numba
import numpy as np

from pipeline import fusion

C, M, N = 20, 1024, 1024
THESIS_S = 0.664
TARGET_MS = 50.0


def _once(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _best(fn, repeat: int) -> float:
    fn()
    return min(_once(fn) for _ in range(repeat))


def _data(rng):
    # Reflection bands per channel over a dark background, 12-bit counts.
    mu = np.full((C, M, N), 40.0, np.float32)
    cols = np.arange(N)
    for c in range(C):
        band = np.abs(((cols + 50 * c) % 400) - 200) < 12
        mu[c][:, band] = 3500.0
    good = np.stack([
        (mu + rng.normal(0, 8, mu.shape).astype(np.float32)).clip(0, 4095) for _ in range(3)
    ])
    g16 = (mu + rng.normal(0, 8, mu.shape)).clip(0, 4095).astype(np.uint16)
    return good, g16


def run(quick: bool) -> str:
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    good, g16 = _data(rng)
    g32 = g16.astype(np.float32)
    repeat = 5 if quick else 15

    teach = {}
    t = time.perf_counter()
    est = fusion.learn_noise(good)
    teach["learn mu_hat, N = 3 (Eq. 6.32, outlier rejection)"] = time.perf_counter() - t
    t = time.perf_counter()
    v = fusion.noise_indicator(est.mean, 1000.0, guard_px=1)
    teach["indicator v, guard 1 px (6.33)"] = time.perf_counter() - t
    rr, cc = np.mgrid[32:M:64, 32:N:64]
    supports = np.column_stack([rr.ravel(), cc.ravel()]).astype(float)
    sample = g32.copy()
    for r, c in supports.astype(int):
        sample[:, r - 2 : r + 3, c - 2 : c + 3] += rng.uniform(50, 800, size=(C, 1, 1))
    t = time.perf_counter()
    snr = fusion.snr_at_supports(sample, est.mean, supports, signal_radius_px=3,
                                 noise_radius_px=6)
    teach[f"SNR at {len(supports)} supports (6.35-6.37)"] = time.perf_counter() - t
    t = time.perf_counter()
    snr_map = fusion.interpolate_supports(snr, supports, (M, N))
    teach["SNR interpolation (6.38)"] = time.perf_counter() - t
    t = time.perf_counter()
    w_sel = fusion.selective_weights(v)
    w_snr = fusion.snr_weights(snr_map, v)
    teach["both weight images"] = time.perf_counter() - t

    def numpy_snr():
        wv = snr_map * v
        den = wv.sum(axis=0)
        return np.divide((g32 * wv).sum(axis=0), den, out=np.zeros_like(den), where=den > 0)

    ref = numpy_snr()
    got = fusion.fuse(g16, w_snr)
    assert np.allclose(got, ref, rtol=1e-4, atol=1e-2), "fusion kernel disagrees with numpy"

    rows = []
    for label, g, w in (
        ("noise-based selective, uint16 image", g16, w_sel),
        ("SNR-weighted, uint16 image", g16, w_snr),
        ("SNR-weighted, float32 image", g32, w_snr),
        ("noise-based selective, uint16 image, packed weights", g16, fusion.pack_weights(w_sel)),
        ("SNR-weighted, uint16 image, packed weights", g16, fusion.pack_weights(w_snr)),
    ):
        best = _best(lambda g=g, w=w: fusion.fuse(g, w), repeat)
        rows.append((label, best))
    packed = fusion.pack_weights(w_snr)
    assert np.allclose(fusion.fuse(g16, packed), ref, rtol=1e-3, atol=0.1)
    ratios = []
    for _ in range(3 if quick else 7):
        t_ours = min(_once(lambda: fusion.fuse(g16, packed)) for _ in range(3))
        ratios.append(_once(numpy_snr) / t_ours)

    out = [
        f"**a) one fusion, C = {C}, {M} x {N}** (target ≤ {TARGET_MS:g} ms; "
        f"thesis {THESIS_S} s ± 0.007 s)\n",
        "| fusion | ours (ms) | thesis (s) | thesis / ours |",
        "|---|---:|---:|---:|",
    ]
    for label, best in rows:
        out.append(f"| {label} | {best * 1e3:.1f} | {THESIS_S} | {THESIS_S / best:.0f}× |")
    out.append(
        f"\nplain numpy Eq. 6.39 / ours (packed, median of pairs): {np.median(ratios):.1f}×\n"
    )
    out += ["**b) teach steps, once each**\n", "| step | s |", "|---|---:|"]
    out += [f"| {k} | {t:.2f} |" for k, t in teach.items()]
    out.append(
        f"\n_{os.cpu_count()} CPUs, numba threads {numba.get_num_threads()}; 1-min load average "
        f"{load0:.1f} at start, {os.getloadavg()[0]:.1f} at end; "
        f"{time.perf_counter() - t0:.0f} s in all ({'quick' if quick else 'full'} mode)._"
    )
    return "\n".join(out)

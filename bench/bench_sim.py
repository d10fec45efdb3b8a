"""Simulator render benchmarks (issue 3 targets: each <= 60 s on the 2-core machine).

- Scanner: 256×256 beams × 9×9 bins, 16 rays per beam (lens with bubbles).
- Transport: 100×100-pixel telecentric camera × 500×500-pixel display (thesis 6.4.2:
  "in the order of one day" with Mitsuba).
Renders bypass the cache; the numba kernels are warmed up (and their JIT/disk-cache
load time reported) first.
"""

from __future__ import annotations

import os
import time

import numba

import sim

_CPU: list[float] = []


def _timed(fn) -> tuple[float, object]:
    """Wall time of one call; its CPU time (all threads) goes to ``_CPU``: on a shared
    machine the CPU time per ray is the steadier figure."""
    c0, t0 = time.process_time(), time.perf_counter()
    out = fn()
    _CPU.append(time.process_time() - c0)
    return time.perf_counter() - t0, out


def run(quick: bool) -> str:
    rows = []
    _CPU.clear()
    t0 = time.perf_counter()
    warm = sim.load_scene("lens-biconvex-bubble")
    sim.render_scanner(warm, spatial=(4, 4), cache=False)
    sim.render_camera(warm, "display", shape=(4, 4), samples_per_pixel=2, cache=False)
    sim.render_scanner(warm, spatial=(4, 4), sampling="object_plane", cache=False)
    warm_s = time.perf_counter() - t0

    n = 64 if quick else 256
    scene = sim.load_scene("lens-biconvex-bubble")
    t, _ = _timed(lambda: sim.render_scanner(scene, spatial=(n, n), angular=(9, 9),
                                             rays_per_beam=16, cache=False))
    rays = n * n * 16
    rows.append((f"scanner {n}×{n}×9×9, 16 rays/beam (lens, 2 bubbles)", t,
                 f"{_CPU[-1] / rays * 1e6:.2f} µs CPU/ray", "—", "≤ 60 s"))
    t, _ = _timed(lambda: sim.render_scanner(scene, spatial=(n, n), angular=(9, 9),
                                             rays_per_beam=16, sampling="object_plane",
                                             cache=False))
    rows.append((f"4f light-field camera {n}×{n}×9×9, 16 rays/cell", t,
                 f"{_CPU[-1] / rays * 1e6:.2f} µs CPU/ray", "—", "—"))

    h = 50 if quick else 100
    sub = sim.load_scene("bubbles-subpixel")
    spp = sub.camera.samples_per_pixel
    t, c = _timed(lambda: sim.render_camera(sub, "display", shape=(h, h), cache=False))
    rows.append((f"transport {h}×{h} camera × 500×500 display, {spp} rays/pixel", t,
                 f"{_CPU[-1] / (h * h * spp) * 1e6:.2f} µs CPU/ray, nnz {c.transport.nnz:,}",
                 "≈ 1 day (Mitsuba, 6.4.2)", "≤ 60 s"))
    t, c = _timed(lambda: sim.render_camera(sub, "lfg", shape=(h, h), cache=False))
    V, U = c.emitter_shape
    rows.append((f"transport {h}×{h} camera × {V}×{U} light-field generator", t,
                 f"{_CPU[-1] / (h * h * spp) * 1e6:.2f} µs CPU/ray, nnz {c.transport.nnz:,}",
                 "—", "—"))

    lines = [
        f"Threads: {numba.get_num_threads()} (cores {os.cpu_count()}); kernel warm-up "
        f"(JIT or numba disk cache): {warm_s:.1f} s.",
        "",
        "| render | wall time (s) | cost | thesis | target |",
        "|---|---:|---|---|---|",
    ]
    lines += [f"| {a} | {b:.2f} | {c_} | {d} | {e} |" for a, b, c_, d, e in rows]
    return "\n".join(lines)


if __name__ == "__main__":
    print(run(quick=False))

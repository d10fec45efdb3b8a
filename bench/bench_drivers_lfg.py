"""LFG and camera driver benchmark: pattern round trips over loopback, camera frame rates.

``run(quick)`` measures, through the real drivers and simulators on 127.0.0.1:

a) ``LfgClient.set_pattern`` (5-byte request; the app draws the stripes) and
   ``set_pixels`` / ``set_image`` round trips (encode, send, decode, draw,
   ACK) on a 1920 x 1080 and a 500 x 500 display, with the bytes each sends;
   the pixel sets are one pixel per 10-pixel lens cell (a calibration set,
   thesis 3.2), a random half-lit mask and a random grey image (worst cases
   for RLE and zlib);
b) a full coded calibration series (Algorithm 3.1 with complements:
   2·(ceil log2 U + ceil log2 V) patterns) against the simulated display;
c) ``SimCamera.snap`` frames per second for a 64 x 64 camera behind a
   600 x 600 LFG render-sized transport, and a 2560 x 2048 frame (the JAI
   GO-5000M of App. A.3) under a single-pixel (area) emitter;
d) ``GenICamCamera.snap`` on ``viky.cti`` (harvesters; free-run fallback:
   start, first frame, stop) — the driver's own overhead, not a real camera's.

Round trips include the simulator's work (drawing the pattern into a float32
display), which a phone app would do on its GPU.
"""

from __future__ import annotations

import asyncio
import os
import statistics
import time

import numpy as np
import scipy.sparse as sp

from drivers.lfg import LfgClient, codec
from sim.devices.camera import SimCamera
from sim.devices.lfg import LfgSimulator


def _ms(samples: list[float]) -> tuple[float, float]:
    s = sorted(samples)
    return statistics.median(s) * 1e3, s[min(len(s) - 1, int(0.95 * len(s)))] * 1e3


async def _lfg_rows(display: tuple[int, int], n: int) -> list[str]:
    rows = []
    V, U = display
    rng = np.random.default_rng(0)
    calib = np.zeros(display, dtype=bool)
    calib[5::10, 5::10] = True
    half = rng.random(display) < 0.5
    image = rng.integers(0, 256, display, dtype=np.uint8)
    async with LfgSimulator(display=display, seed=0) as sim:
        client = LfgClient("127.0.0.1", sim.port, timeout_s=10.0, heartbeat_s=1.0)
        info = await client.connect(timeout_s=5.0)
        nb = info.code_bits["u"]

        async def timed(label, make, wire_bytes):
            samples = []
            for i in range(n):
                t0 = time.perf_counter()
                await make(i)
                samples.append(time.perf_counter() - t0)
            med, p95 = _ms(samples)
            rows.append(f"| {U}×{V} | {label} | {wire_bytes:,} | {med:.2f} | {p95:.2f} |")

        await timed(
            "set_pattern gray u",
            lambda i: client.set_pattern("gray", "u", i % nb, inverted=bool(i & 1)),
            codec.OVERHEAD + 5,
        )
        for label, mask in (
            (f"set_pixels calibration ({int(calib.sum())} px)", calib),
            ("set_pixels random half", half),
        ):
            enc, size = codec.choose_encoding(mask)
            await timed(
                f"{label}, {enc.name}",
                lambda i, m=mask: client.set_pixels(m),
                codec.OVERHEAD + 10 + size,
            )
        await timed(
            "set_image random (raw)",
            lambda i: client.set_image(image),
            len(codec.encode_message(codec.SetImage(image), 1)),
        )
        # A whole coded series: u and v bits, each with its complement.
        series = [
            (axis, bit, inv)
            for axis in ("u", "v")
            for bit in range(info.code_bits[axis])
            for inv in (False, True)
        ]
        t0 = time.perf_counter()
        for axis, bit, inv in series:
            await client.set_pattern("gray", axis, bit, inverted=inv)
        total = time.perf_counter() - t0
        rows.append(
            f"| {U}×{V} | calibration series, {len(series)} patterns | "
            f"{len(series) * (codec.OVERHEAD + 5):,} | {total * 1e3:.1f} (total) | |"
        )
        await client.close()
    return rows


async def _camera_rows(n: int) -> list[str]:
    rows = []
    rng = np.random.default_rng(0)
    # 64 x 64 camera behind a 600 x 600 display: ~2 display pixels per camera pixel
    H = W = 64
    P = 600 * 600
    nnz = 2
    T = sp.csr_matrix(
        (
            rng.uniform(0, 0.5, H * W * nnz).astype(np.float32),
            (np.repeat(np.arange(H * W), nnz), rng.integers(0, P, H * W * nnz)),
        ),
        shape=(H * W, P),
    )
    display = rng.random(P).astype(np.float32)
    big = sp.csr_matrix(np.full((2048 * 2560, 1), 0.5, dtype=np.float32))
    for label, provider, pattern, frames in (
        ("64×64, LFG 600×600 emitter", lambda: (T, (H, W)), lambda: display, n),
        ("2560×2048, area emitter", lambda: (big, (2048, 2560)), None, max(3, n // 10)),
    ):
        cam = SimCamera(provider, pattern, seed=0)
        await cam.connect()
        await cam.configure(exposure_us=10000.0)
        await cam.snap(timeout_s=30.0)
        t0 = time.perf_counter()
        for _ in range(frames):
            await cam.snap(timeout_s=30.0)
        dt = (time.perf_counter() - t0) / frames
        rows.append(f"| SimCamera {label}, Mono12 | {1 / dt:.1f} | {dt * 1e3:.1f} |")
        await cam.close()
    try:
        import genicam

        from drivers.camera import GenICamCamera

        viky = os.path.join(os.path.dirname(genicam.__file__), "viky.cti")
        cam = GenICamCamera(viky)
        await cam.connect(timeout_s=20.0)
        await cam.configure(exposure_us=1000.0, pixel_format="Mono8")
        await cam.set_feature("AcquisitionFrameRate", 200.0)
        await cam.snap(timeout_s=5.0)
        frames = max(5, n // 5)
        t0 = time.perf_counter()
        for _ in range(frames):
            await cam.snap(timeout_s=5.0)
        dt = (time.perf_counter() - t0) / frames
        info = cam.info
        rows.append(
            f"| GenICamCamera on viky.cti {info.width}×{info.height} Mono8, free-run "
            f"(start/fetch/stop per snap) | {1 / dt:.1f} | {dt * 1e3:.1f} |"
        )
        await cam.close()
    except Exception as exc:  # the benchmark still reports the rest
        rows.append(f"| GenICamCamera on viky.cti: not measured ({exc}) | | |")
    return rows


async def _run(quick: bool) -> str:
    n = 30 if quick else 200
    lfg = [
        "| display U×V | request | bytes on the wire | median ms | p95 ms |",
        "|---|---|---:|---:|---:|",
    ]
    for display in ((1080, 1920), (500, 500)):
        lfg += await _lfg_rows(display, n)
    cam = ["| camera | frames/s | ms/frame |", "|---|---:|---:|"]
    cam += await _camera_rows(n)
    return "\n".join(
        [
            "LFG round trips over loopback (LfgClient -> LfgSimulator, heartbeat on):",
            "",
            *lfg,
            "",
            "Camera snaps:",
            "",
            *cam,
        ]
    )


def run(quick: bool) -> str:
    """Measure and return the Markdown tables."""
    return asyncio.run(_run(quick))

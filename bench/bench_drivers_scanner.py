"""Scanner and PSD drivers: decode + assembly throughput, and PSD read time over Modbus.

Rows:

* codec only: a pre-encoded 1000×1397×3×3 uint16 map (25 MB) fed to the
  ``FrameDecoder`` in 64 KiB chunks and assembled into (M, N, J, K), no I/O.
* driver over loopback: ``ScannerDevice.scan`` against the simulator on the
  same event loop (TCP ``socket://``, the pyusb backend, a pty), timed from the
  simulator's first LINE frame to ``scan()``'s return; the whole-scan row adds
  the simulator's render and seeded noise at START. Both ends share the
  machine's 2 cores and one event loop, so this is a lower bound for the driver.
* PSD: ``PsdDevice.read_means`` of 1000×1397 points over Modbus TCP on
  loopback; quick mode reads fewer lines and extrapolates (marked).
"""

from __future__ import annotations

import asyncio
import time
from types import SimpleNamespace

import numpy as np

from drivers.psd import PsdDevice
from drivers.scanner import ScanConfig, ScannerDevice, codec
from sim.devices.psd import PsdSimulator
from sim.devices.scanner import ScannerSimulator

J = K = 3
POINTS = 1397
LINES_FULL = 1000


def _render(lines: int, points: int) -> SimpleNamespace:
    rng = np.random.default_rng(0)
    a = rng.random((lines, points, J, K), dtype=np.float32) ** 4
    a[:, :, J // 2, K // 2] += 2.0
    a *= 0.9 / a.sum(axis=(2, 3), keepdims=True)
    return SimpleNamespace(deflection_map=a)


def _codec_only(lines: int) -> tuple[float, int]:
    counts = np.random.default_rng(0).integers(0, 4096, size=(lines, POINTS, J, K), dtype=np.uint16)
    stream = b"".join(codec.encode_line(m, counts[m], m & 0xFFFF) for m in range(lines))
    out = np.empty_like(counts)
    flat = out.reshape(lines, -1)
    view = memoryview(stream)
    dt = float("inf")
    for _ in range(3):  # best of three: the machine is shared
        dec = codec.FrameDecoder()
        t0 = time.perf_counter()
        for i in range(0, len(stream), 1 << 16):
            for frame in dec.feed(view[i : i + (1 << 16)]):
                msg = frame.message
                flat[msg.index] = msg.values()
        dt = min(dt, time.perf_counter() - t0)
    assert np.array_equal(out, counts)
    return dt, counts.nbytes


async def _scan(link: str, lines: int) -> tuple[float, float, int]:
    sim = ScannerSimulator(_render, seed=0, max_lines=4096, max_points=4096)
    try:
        if link == "tcp":
            dev = ScannerDevice.from_url(await sim.serve_tcp(), line_timeout_s=10.0)
        elif link == "pty":
            dev = ScannerDevice.from_url(await sim.serve_pty(), line_timeout_s=10.0)
        else:
            dev = ScannerDevice.from_url(
                "usb://1209:4c44", usb_backend=sim.usb_backend(), line_timeout_s=10.0
            )
        try:
            await dev.connect(5.0)
            await dev.configure(ScanConfig(lines, POINTS))
            t0 = time.perf_counter()
            a = await dev.scan(timeout_s=600.0)
            t1 = time.perf_counter()
        finally:
            await dev.close()
        assert np.array_equal(a, sim.scans[0].counts)
        # The simulator renders and draws the noise for the whole map at START; the
        # link and the driver are timed from its first LINE frame to scan()'s return.
        streaming = t1 - sim.scans[0].stream_started
        return t1 - t0, t1 - t0 - streaming, streaming, a.nbytes
    finally:
        await sim.close()


async def _psd(lines: int) -> tuple[float, int]:
    w = np.random.default_rng(0).normal(0, 0.05, size=(lines, POINTS, 2)).astype(np.float32)
    async with PsdSimulator(seed=0) as sim:
        host, port = await sim.serve_tcp()
        dev = PsdDevice.tcp(host, port, timeout_s=2.0)
        try:
            await dev.connect()
            await dev.arm(lines, POINTS)
            sim.load(w)
            n0 = dev.requests
            t0 = time.perf_counter()
            got = await dev.read_means(lines, POINTS, timeout_s=3600.0)
            dt = time.perf_counter() - t0
            requests = dev.requests - n0
        finally:
            await dev.close()
    assert np.array_equal(got, w)
    return dt, requests


def run(quick: bool) -> str:
    lines = 200 if quick else LINES_FULL
    mb_full = LINES_FULL * POINTS * J * K * 2 / 1e6
    rows = [
        "| measurement | map | time | throughput | target / thesis |",
        "|---|---|---:|---:|---|",
    ]
    dt, nbytes = _codec_only(lines)
    rows.append(
        f"| scanner codec only: decode + assemble | {lines}×{POINTS}×{J}×{K} u16 "
        f"({nbytes / 1e6:.1f} MB) | {dt:.3f} s | {nbytes / dt / 1e6:.0f} MB/s | ≥ 100 MB/s |"
    )
    for link in ("tcp", "usb", "pty"):
        n = lines if link != "pty" else max(50, lines // 4)
        total, prep, streaming, nbytes = asyncio.run(_scan(link, n))
        label = {"tcp": "TCP socket://", "usb": "pyusb backend", "pty": "pty (pyserial)"}[link]
        rows.append(
            f"| scanner driver over {label}: first LINE sent → map returned | "
            f"{n}×{POINTS}×{J}×{K} ({nbytes / 1e6:.1f} MB) | {streaming:.3f} s | "
            f"{nbytes / streaming / 1e6:.0f} MB/s | ≥ 100 MB/s |"
        )
        rows.append(
            f"| … whole scan() incl. simulator render + noise at START ({prep:.2f} s) | | "
            f"{total:.3f} s | {nbytes / total / 1e6:.0f} MB/s | — |"
        )
    psd_lines = 20 if quick else LINES_FULL
    dt, requests = asyncio.run(_psd(psd_lines))
    per_req_ms = dt / requests * 1e3
    full_s = dt / psd_lines * LINES_FULL
    note = "" if psd_lines == LINES_FULL else f" (measured {psd_lines} lines, extrapolated)"
    rows.append(
        f"| PSD read_means over Modbus TCP | {LINES_FULL}×{POINTS}×2 f32{note} | {full_s:.1f} s "
        f"| {requests / psd_lines:.0f} requests/line, {per_req_ms:.2f} ms/request "
        f"| thesis: 1.2 s |"
    )
    rows.append("")
    rows.append(f"Full map = {mb_full:.1f} MB of detector values.")
    return "\n".join(rows)

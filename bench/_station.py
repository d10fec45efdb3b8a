"""Helpers the station benchmarks share."""

from __future__ import annotations

import asyncio
import time

import httpx


async def wait_ready(c: httpx.AsyncClient, timeout_s: float = 900.0) -> None:
    """Wait until the station's ``/ready`` answers 200.

    The daemon opens its port before devices connect and kernels warm up (``/ready``
    answers 503 ``{"warming": true}`` meanwhile), so a benchmark must wait for it
    before it prepares recipes or submits parts.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        r = await c.get("/ready")
        if r.status_code == 200:
            return
        if time.monotonic() > deadline:
            raise RuntimeError(f"station not ready after {timeout_s:.0f} s: {r.text}")
        await asyncio.sleep(0.1)

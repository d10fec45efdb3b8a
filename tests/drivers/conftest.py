"""Fixtures of the driver tests."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable

import pytest


@pytest.fixture
def eventually() -> Callable[..., Awaitable[bool]]:
    """``await eventually(condition, timeout_s=3.0)``: wait until ``condition()`` holds
    (the simulators run on the test's own loop), polling every 10 ms; its last value."""

    async def wait(condition: Callable[[], object], timeout_s: float = 3.0) -> bool:
        for _ in range(int(timeout_s / 0.01)):
            if condition():
                return True
            await asyncio.sleep(0.01)
        return bool(condition())

    return wait

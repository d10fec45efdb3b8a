"""Test-wide fixtures.

``_no_leaked_tasks`` fails any async test that leaves an asyncio task running
(a device reader, a server loop): leaked tasks are how a daemon hangs on
shutdown, so they are bugs, not noise.
"""

from __future__ import annotations

import asyncio
import inspect
import os
from pathlib import Path

import pytest
import pytest_asyncio

# Renders made by tests go to a throwaway cache, never the user's.
os.environ.setdefault(
    "LFINSPECT_CACHE_DIR", str(Path(__file__).resolve().parent.parent / ".cache" / "test-renders")
)


async def cancel_leaked_tasks(before: set[asyncio.Task]) -> list[str]:
    """Cancel tasks started since ``before`` that are still running; return their names."""
    # Let tasks that were just cancelled or finished run their last step.
    for _ in range(3):
        await asyncio.sleep(0)
    current = asyncio.current_task()
    leaked = [t for t in asyncio.all_tasks() - before if t is not current and not t.done()]
    for task in leaked:
        task.cancel()
    await asyncio.gather(*leaked, return_exceptions=True)
    return sorted(f"{t.get_name()}:{t.get_coro()!r}" for t in leaked)


@pytest_asyncio.fixture
async def _async_task_leak_check():
    before = set(asyncio.all_tasks())
    yield
    leaked = await cancel_leaked_tasks(before)
    if leaked:
        pytest.fail(f"test leaked {len(leaked)} asyncio task(s): {', '.join(leaked)}")


@pytest.fixture(autouse=True)
def _no_leaked_tasks(request):
    if inspect.iscoroutinefunction(getattr(request, "function", None)):
        request.getfixturevalue("_async_task_leak_check")
    yield


@pytest.fixture
def test_output_dir(request) -> Path:
    """A per-test folder under ``test-output/`` for screenshots and charts."""
    path = Path(__file__).resolve().parent.parent / "test-output" / request.node.name
    path.mkdir(parents=True, exist_ok=True)
    return path

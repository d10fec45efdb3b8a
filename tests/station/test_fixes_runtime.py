"""Stopping continuous mode while a submission is half-way must leave no job in Processing."""

from __future__ import annotations

import asyncio
import threading

from tests.station.conftest import mock_station
from tests.station.test_api_mock import prepare


async def test_stop_continuous_during_insert_leaves_no_processing_row(mock_settings):
    async with mock_station(mock_settings()) as c:
        await prepare(c)
        st = c.station
        started, release = threading.Event(), threading.Event()
        real_insert = st.store.insert_job
        calls = 0

        def slow_insert(row):
            # The second submission blocks inside the committed insert's thread, the way a
            # slow disk holds it, while the continuous loop gets cancelled.
            nonlocal calls
            calls += 1
            if calls == 2:
                real_insert(row)  # committed ...
                started.set()
                release.wait(10)  # ... but the coroutine has not queued the job yet
                return
            real_insert(row)

        st.store.insert_job = slow_insert
        c.scanner.gate = asyncio.Event()  # hold the first job in acquisition
        r = await c.post("/api/v1/system/continuous", json={"recipe_id": "fake"})
        assert r.status_code == 200
        assert await asyncio.to_thread(started.wait, 10)
        stop = asyncio.create_task(c.delete("/api/v1/system/continuous"))
        await asyncio.sleep(0.05)  # the cancellation reaches the loop inside the insert
        release.set()
        r = await stop
        assert r.status_code == 200
        c.scanner.gate.set()
        await st.wait_idle(10)
        items = (await c.get("/api/v1/results")).json()["items"]
        states = sorted(i["result_state"] for i in items)
        assert len(items) == 2
        assert "Processing" not in states, states
        aborted = [i for i in items if i["result_state"] == "Aborted"]
        assert len(aborted) == 1
        body = (await c.get(f"/api/v1/results/{aborted[0]['job_id']}")).json()
        assert "cancelled before the job was queued" in body["content"]["reason"]
        assert (await c.get("/api/v1/system")).json()["state"] == "Ready"

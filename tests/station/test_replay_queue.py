"""Issue 27: concurrent replays are a bounded queue — one (or ``replays.max_running``) at a
time, ``replays.max_queued`` waiting, 429 with Retry-After beyond; each with workers
within the memory budget; every accepted replay completes."""

from __future__ import annotations

import asyncio
import threading

from tests.station.conftest import mock_station


def _fakes(monkeypatch):
    """prepare/run of station.replay replaced: a run holds until released and records how
    many ran at once and with how many workers."""
    import station.replay as replay

    seen = {"now": 0, "max": 0, "workers": []}
    lock, release = threading.Lock(), threading.Event()

    def prepare(var_dir, recipe, since, part_glob=None, *, archive_root=None):
        return {"recipe": {"id": "r", "version": 1, "method": "cmd"}, "taught": {},
                "parts": [{"job_id": "j1", "part_id": "p1"}]}

    def run(prepared, *, replay_id=None, serial=False, workers=None, on_progress=None, **kw):
        with lock:
            seen["now"] += 1
            seen["max"] = max(seen["max"], seen["now"])
            seen["workers"].append(workers)
        try:
            assert release.wait(30), "never released"
            on_progress(1, 1)
            return {"replay_id": replay_id, "state": "completed", "parts": 1, "failed": [],
                    "changed": [], "confusion": {}}
        finally:
            with lock:
                seen["now"] -= 1

    monkeypatch.setattr(replay, "prepare_replay", prepare)
    monkeypatch.setattr(replay, "run_replay", run)
    return seen, release


async def test_concurrent_replays_queue_refuse_beyond_and_all_complete(mock_settings,
                                                                      monkeypatch):
    seen, release = _fakes(monkeypatch)
    settings = mock_settings(replays={"max_running": 1, "max_queued": 2, "retry_after_s": 7,
                                      "worker_memory_mb": 512},
                             jobs={"memory_budget_mb": 1024})
    async with mock_station(settings) as c:
        body = {"recipe": "r", "since": "2026-01-01", "workers": 8}
        answers = await asyncio.gather(*(c.post("/api/v1/replays", json=body)
                                         for _ in range(4)))
        codes = sorted(r.status_code for r in answers)
        assert codes == [202, 202, 202, 429], [r.text for r in answers]
        busy = next(r for r in answers if r.status_code == 429)
        assert busy.headers["Retry-After"] == "7"
        assert busy.json()["error"]["code"] == "replays_busy"
        accepted = [r.json() for r in answers if r.status_code == 202]
        assert sorted(a["state"] for a in accepted) == ["queued", "queued", "running"]
        release.set()
        async with asyncio.timeout(30):
            while c.station.replays.tasks():  # noqa: ASYNC110  (polled: no event to wait on)
                await asyncio.sleep(0.02)
        for a in accepted:
            doc = (await c.get(f"/api/v1/replays/{a['replay_id']}")).json()
            assert doc["state"] == "completed", doc
        assert seen["max"] == 1  # one at a time
        assert seen["workers"] == [2, 2, 2]  # 8 asked, 1024 MB / 512 MB per worker
        # The queue is free again.
        again = await c.post("/api/v1/replays", json={**body, "serial": True})
        assert again.status_code == 202 and again.json()["state"] == "running"
        async with asyncio.timeout(30):
            while c.station.replays.tasks():  # noqa: ASYNC110
                await asyncio.sleep(0.02)
        assert seen["workers"][-1] is None  # serial: no worker processes

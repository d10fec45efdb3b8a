"""Replays: re-judge archived raw acquisitions with a recipe version (:mod:`station.replay`).

:class:`ReplayService` queues a replay and runs it in a background thread (work units on
Dask, or in this process with ``serial``): at most ``replays.max_running`` at once, up to
``replays.max_queued`` waiting (beyond them 429 with Retry-After), each with at most
``jobs.memory_budget_mb / replays.worker_memory_mb`` worker processes. It keeps each
replay's document (state, progress, report) in the :class:`~station.replay.ReplayStore`
and answers the replay routes. The results store is
never written; the start is audited.
"""

from __future__ import annotations

import asyncio
import logging
import os
import time
from typing import Any

from station.errors import InvalidRequestError, NotFoundError, RetryLaterError
from station.settings import Settings
from station.store import Store

__all__ = ["ReplayService", "ReplaysBusyError"]

log = logging.getLogger("station.api.routes.replays")


class ReplaysBusyError(RetryLaterError):
    status_code = 429
    default_code = "replays_busy"

    def __init__(self, pending: int, retry_after_s: int) -> None:
        super().__init__(f"{pending} replays are running or queued (replays.max_running + "
                         "replays.max_queued)", retry_after_s, device="replay")


class ReplayService:
    """The replays of one station (their tasks are kept referenced while they run)."""

    def __init__(self, settings: Settings, store: Store) -> None:
        self.settings, self.store = settings, store
        self._tasks: dict[str, asyncio.Task] = {}  # running and queued replays
        self._slots: asyncio.Semaphore | None = None  # made on the loop, at the first start

    def tasks(self) -> list[asyncio.Task]:
        return list(self._tasks.values())

    def _replays(self):
        from station.replay import ReplayStore

        return ReplayStore(self.settings.var_dir)

    def _workers(self, asked: int | None) -> int:
        """Worker processes for one replay: as asked (default: the CPU count), at most
        ``jobs.memory_budget_mb / replays.worker_memory_mb``."""
        cap = max(1, int(self.settings.jobs.memory_budget_mb
                         // self.settings.replays.worker_memory_mb))
        return max(1, min(asked or os.cpu_count() or 1, cap))

    async def start(self, recipe: str, since: str, part_id: str | None, *,
                    workers: int | None, serial: bool, who: str) -> dict[str, Any]:
        """Queue a replay; returns ``replay_id``, ``state`` (running or queued) and the
        number of ``parts``. Beyond ``replays.max_running + replays.max_queued`` replays
        not yet ended it raises :class:`ReplaysBusyError` (429 with Retry-After)."""
        from station.replay import new_replay_id, prepare_replay, run_replay

        settings, cfg = self.settings, self.settings.replays
        if self._slots is None:
            self._slots = asyncio.Semaphore(cfg.max_running)
        if len(self._tasks) >= cfg.max_running + cfg.max_queued:
            raise ReplaysBusyError(len(self._tasks), cfg.retry_after_s)
        try:
            prepared = await asyncio.to_thread(prepare_replay, settings.var_dir, recipe,
                                               since, part_id,
                                               archive_root=settings.store.archive_url)
        except ValueError as exc:
            raise InvalidRequestError(str(exc), device="replay",
                                      hint="recipe ID[@VERSION], since YYYY-MM-DD") from None
        if len(self._tasks) >= cfg.max_running + cfg.max_queued:  # others came meanwhile
            raise ReplaysBusyError(len(self._tasks), cfg.retry_after_s)
        store = self._replays()
        rid = new_replay_id()
        total = len(prepared["parts"])
        n_workers = None if serial else self._workers(workers)
        queued = len(self._tasks) >= cfg.max_running  # a slot is free only below that
        doc = {"replay_id": rid, "state": "queued" if queued else "running", "recipe": {
            "id": prepared["recipe"]["id"], "version": prepared["recipe"]["version"],
            "method": prepared["recipe"]["method"]}, "since": since,
            "part_id": part_id, "progress": {"done": 0, "total": total},
            "workers": n_workers, "started_at": time.time(), "started_by": who}
        last = [0.0]

        def on_progress(done: int, n: int) -> None:
            now = time.monotonic()
            if done == n or now - last[0] > 0.5:
                last[0] = now
                store.save({**doc, "progress": {"done": done, "total": n}})

        def work() -> None:
            try:
                report = run_replay(prepared, replay_id=rid, serial=serial, workers=n_workers,
                                    on_progress=on_progress)
                store.save({**doc, **report, "finished_at": time.time()})
            except Exception as exc:  # the replay fails, the station goes on
                log.exception("replay %s failed", rid)
                store.save({**doc, "state": "failed", "error": f"{type(exc).__name__}: {exc}",
                            "finished_at": time.time()})

        async def run() -> None:
            async with self._slots:  # type: ignore[union-attr]  # one slot per running replay
                doc["state"] = "running"
                await asyncio.to_thread(store.save, doc)
                await asyncio.to_thread(work)

        # Counted before the first await below, so concurrent starts see it.
        task = asyncio.create_task(run(), name=f"replay:{rid}")
        self._tasks[rid] = task
        task.add_done_callback(lambda _t: self._tasks.pop(rid, None))
        await asyncio.to_thread(store.save, doc)
        await asyncio.to_thread(self.store.audit, who, "replay.start", rid, None,
                                {k: doc[k] for k in ("recipe", "since", "part_id", "workers")})
        return {"replay_id": rid, "state": "queued" if queued else "running", "parts": total}

    async def list(self, limit: int) -> list[dict[str, Any]]:
        """Newest first: state, progress and confusion table of each replay."""
        return await asyncio.to_thread(self._replays().list, limit)

    async def get(self, replay_id: str) -> dict[str, Any]:
        """The replay's document without its per-part results (404 for an unknown id)."""
        doc = await asyncio.to_thread(self._get, replay_id)
        return {k: v for k, v in doc.items() if k != "results"}

    async def result(self, replay_id: str, job_id: str) -> dict[str, Any]:
        """The replayed result of one part beside a link to the stored one."""
        doc = await asyncio.to_thread(self._get, replay_id)
        res = (doc.get("results") or {}).get(job_id)
        if res is None:
            raise NotFoundError(f"replay {replay_id!r} has no result for job {job_id!r}",
                                device="replay", hint="see the replay's 'changed' and 'failed'")
        return {"replay_id": replay_id, "job_id": job_id,
                "stored": f"/api/v1/results/{job_id}", **res}

    def _get(self, replay_id: str) -> dict[str, Any]:
        doc = self._replays().get(replay_id)
        if doc is None:
            raise NotFoundError(f"unknown replay {replay_id!r}", device="replay",
                                hint="GET /api/v1/replays lists them")
        return doc

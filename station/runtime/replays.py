"""Replays: re-judge archived raw acquisitions with a recipe version (:mod:`station.replay`).

:class:`ReplayService` starts a replay in a background thread (work units on Dask, or in
this process with ``serial``), keeps its document (state, progress, report) in the
:class:`~station.replay.ReplayStore` and answers the replay routes. The results store is
never written; the start is audited.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

from station.errors import InvalidRequestError, NotFoundError
from station.settings import Settings
from station.store import Store

__all__ = ["ReplayService"]

log = logging.getLogger("station.api.routes.replays")


class ReplayService:
    """The replays of one station (their tasks are kept referenced while they run)."""

    def __init__(self, settings: Settings, store: Store) -> None:
        self.settings, self.store = settings, store
        self._tasks: dict[str, asyncio.Task] = {}

    def _replays(self):
        from station.replay import ReplayStore

        return ReplayStore(self.settings.var_dir)

    async def start(self, recipe: str, since: str, part_id: str | None, *,
                    workers: int | None, serial: bool, who: str) -> dict[str, Any]:
        """Start a replay; returns ``replay_id``, ``state`` and the number of ``parts``."""
        from station.replay import new_replay_id, prepare_replay, run_replay

        settings = self.settings
        try:
            prepared = await asyncio.to_thread(prepare_replay, settings.var_dir, recipe,
                                               since, part_id,
                                               archive_root=settings.store.archive_url)
        except ValueError as exc:
            raise InvalidRequestError(str(exc), device="replay",
                                      hint="recipe ID[@VERSION], since YYYY-MM-DD") from None
        store = self._replays()
        rid = new_replay_id()
        total = len(prepared["parts"])
        doc = {"replay_id": rid, "state": "running", "recipe": {
            "id": prepared["recipe"]["id"], "version": prepared["recipe"]["version"],
            "method": prepared["recipe"]["method"]}, "since": since,
            "part_id": part_id, "progress": {"done": 0, "total": total},
            "started_at": time.time(), "started_by": who}
        store.save(doc)
        self.store.audit(who, "replay.start", rid, None,
                         {k: doc[k] for k in ("recipe", "since", "part_id")})
        last = [0.0]

        def on_progress(done: int, n: int) -> None:
            now = time.monotonic()
            if done == n or now - last[0] > 0.5:
                last[0] = now
                store.save({**doc, "progress": {"done": done, "total": n}})

        def work() -> None:
            try:
                report = run_replay(prepared, replay_id=rid, serial=serial, workers=workers,
                                    on_progress=on_progress)
                store.save({**doc, **report, "finished_at": time.time()})
            except Exception as exc:  # the replay fails, the station goes on
                log.exception("replay %s failed", rid)
                store.save({**doc, "state": "failed", "error": f"{type(exc).__name__}: {exc}",
                            "finished_at": time.time()})

        task = asyncio.create_task(asyncio.to_thread(work))
        self._tasks[rid] = task
        task.add_done_callback(lambda _t: self._tasks.pop(rid, None))
        return {"replay_id": rid, "state": "running", "parts": total}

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

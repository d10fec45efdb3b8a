"""Replays (admin): re-judge archived raw acquisitions with a recipe version (station/replay.py).

``POST /api/v1/replays`` {``recipe``: "ID[@VERSION]", ``since``: date, ``part_id``: glob}
starts one in the background (202 with its id); ``GET /api/v1/replays/{id}`` gives its
state, progress (``done``/``total``) and, once completed, the report: the confusion table
old against new verdicts and the parts that changed with links to both results;
``GET /api/v1/replays/{id}/results/{job_id}`` is one replayed result. The results store
is never written. Work units run on Dask (``STATION_DASK_SCHEDULER`` or a LocalCluster).
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

from fastapi import APIRouter, Query
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field

from station.api.deps import Admin, StationDep
from station.errors import InvalidRequestError, NotFoundError

router = APIRouter(prefix="/api/v1/replays", tags=["replays"])
log = logging.getLogger(__name__)

#: Replays running in this process (their tasks are kept referenced).
_TASKS: dict[str, asyncio.Task] = {}


class ReplayCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    recipe: str = Field(min_length=1, max_length=80, description="ID or ID@VERSION")
    since: str = Field(min_length=1, max_length=64, description="date or ISO time (UTC)")
    part_id: str | None = Field(None, min_length=1, max_length=256,
                                description="glob on part ids (SQLite GLOB)")
    workers: int | None = Field(None, ge=1, le=64, description="LocalCluster workers")
    serial: bool = Field(False, description="replay in the station's process, no Dask")


def _store(station: Any):
    from station.replay import ReplayStore

    return ReplayStore(station.settings.var_dir)


@router.post("", operation_id="create_replay", status_code=202,
             responses={422: {"description": "invalid body, recipe, version or date"}})
async def create_replay(body: ReplayCreate, station: StationDep, caller: Admin) -> JSONResponse:
    """Start a replay; poll ``GET /api/v1/replays/{replay_id}`` for progress and the report."""
    from station.replay import new_replay_id, prepare_replay, run_replay

    settings = station.settings
    try:
        prepared = await asyncio.to_thread(prepare_replay, settings.var_dir, body.recipe,
                                           body.since, body.part_id,
                                           archive_root=settings.store.archive_url)
    except ValueError as exc:
        raise InvalidRequestError(str(exc), device="replay",
                                  hint="recipe ID[@VERSION], since YYYY-MM-DD") from None
    store = _store(station)
    rid = new_replay_id()
    total = len(prepared["parts"])
    doc = {"replay_id": rid, "state": "running", "recipe": {
        "id": prepared["recipe"]["id"], "version": prepared["recipe"]["version"],
        "method": prepared["recipe"]["method"]}, "since": body.since,
        "part_id": body.part_id, "progress": {"done": 0, "total": total},
        "started_at": time.time(), "started_by": caller.who}
    store.save(doc)
    station.store.audit(caller.who, "replay.start", rid, None,
                        {k: doc[k] for k in ("recipe", "since", "part_id")})
    last = [0.0]

    def on_progress(done: int, n: int) -> None:
        now = time.monotonic()
        if done == n or now - last[0] > 0.5:
            last[0] = now
            store.save({**doc, "progress": {"done": done, "total": n}})

    def work() -> None:
        try:
            report = run_replay(prepared, replay_id=rid, serial=body.serial,
                                workers=body.workers, on_progress=on_progress)
            store.save({**doc, **report, "finished_at": time.time()})
        except Exception as exc:  # the replay fails, the station goes on
            log.exception("replay %s failed", rid)
            store.save({**doc, "state": "failed", "error": f"{type(exc).__name__}: {exc}",
                        "finished_at": time.time()})

    task = asyncio.create_task(asyncio.to_thread(work))
    _TASKS[rid] = task
    task.add_done_callback(lambda _t: _TASKS.pop(rid, None))
    return JSONResponse({"replay_id": rid, "state": "running", "parts": total},
                        status_code=202, headers={"Location": f"/api/v1/replays/{rid}"})


@router.get("", operation_id="list_replays")
async def list_replays(station: StationDep, caller: Admin,
                       limit: int = Query(50, ge=1, le=500)) -> dict:
    """Newest first: state, progress and confusion table of each replay."""
    return {"items": await asyncio.to_thread(_store(station).list, limit)}


def _get(station: Any, replay_id: str) -> dict[str, Any]:
    doc = _store(station).get(replay_id)
    if doc is None:
        raise NotFoundError(f"unknown replay {replay_id!r}", device="replay",
                            hint="GET /api/v1/replays lists them")
    return doc


@router.get("/{replay_id}", operation_id="get_replay")
async def get_replay(replay_id: str, station: StationDep, caller: Admin) -> dict:
    """State (running, completed, failed), ``progress`` and, when completed, the report
    (``confusion[old][new]``, ``changed`` with links, ``failed``, ``parts_per_s``)."""
    doc = await asyncio.to_thread(_get, station, replay_id)
    return {k: v for k, v in doc.items() if k != "results"}


@router.get("/{replay_id}/results/{job_id}", operation_id="get_replay_result")
async def get_replay_result(replay_id: str, job_id: str, station: StationDep,
                            caller: Admin) -> dict:
    """The replayed result of one part (verdict, reason, defects) beside the stored one."""
    doc = await asyncio.to_thread(_get, station, replay_id)
    res = (doc.get("results") or {}).get(job_id)
    if res is None:
        raise NotFoundError(f"replay {replay_id!r} has no result for job {job_id!r}",
                            device="replay", hint="see the replay's 'changed' and 'failed'")
    return {"replay_id": replay_id, "job_id": job_id, "stored": f"/api/v1/results/{job_id}",
            **res}

"""Replays (admin): re-judge archived raw acquisitions with a recipe version (station/replay.py).

``POST /api/v1/replays`` {``recipe``: "ID[@VERSION]", ``since``: date, ``part_id``: glob}
starts one in the background (202 with its id); ``GET /api/v1/replays/{id}`` gives its
state, progress (``done``/``total``) and, once completed, the report: the confusion table
old against new verdicts and the parts that changed with links to both results;
``GET /api/v1/replays/{id}/results/{job_id}`` is one replayed result. The results store
is never written. Work units run on Dask (``STATION_DASK_SCHEDULER`` or a LocalCluster).
"""

from __future__ import annotations

from fastapi import APIRouter, Query
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field

from station.api import models
from station.api.deps import Admin, ReplaysDep

router = APIRouter(prefix="/api/v1/replays", tags=["replays"])


class ReplayCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    recipe: str = Field(min_length=1, max_length=80, description="ID or ID@VERSION")
    since: str = Field(min_length=1, max_length=64, description="date or ISO time (UTC)")
    part_id: str | None = Field(None, min_length=1, max_length=256,
                                description="glob on part ids (SQLite GLOB)")
    workers: int | None = Field(None, ge=1, le=64, description="LocalCluster workers")
    serial: bool = Field(False, description="replay in the station's process, no Dask")


@router.post("", operation_id="create_replay", response_model=models.ReplayStarted, status_code=202,
             responses={422: {"description": "invalid body, recipe, version or date"}})
async def create_replay(body: ReplayCreate, replays: ReplaysDep, caller: Admin) -> JSONResponse:
    """Start a replay; poll ``GET /api/v1/replays/{replay_id}`` for progress and the report."""
    out = await replays.start(body.recipe, body.since, body.part_id, workers=body.workers,
                              serial=body.serial, who=caller.who)
    return JSONResponse(out, status_code=202,
                        headers={"Location": f"/api/v1/replays/{out['replay_id']}"})


@router.get("", operation_id="list_replays", response_model=models.ReplayList)
async def list_replays(replays: ReplaysDep, caller: Admin,
                       limit: int = Query(50, ge=1, le=500)) -> dict:
    """Newest first: state, progress and confusion table of each replay."""
    return {"items": await replays.list(limit)}


@router.get("/{replay_id}", operation_id="get_replay", response_model=models.Replay)
async def get_replay(replay_id: str, replays: ReplaysDep, caller: Admin) -> dict:
    """State (running, completed, failed), ``progress`` and, when completed, the report
    (``confusion[old][new]``, ``changed`` with links, ``failed``, ``parts_per_s``)."""
    return await replays.get(replay_id)


@router.get("/{replay_id}/results/{job_id}", operation_id="get_replay_result",
            response_model=models.ReplayResult)
async def get_replay_result(replay_id: str, job_id: str, replays: ReplaysDep,
                            caller: Admin) -> dict:
    """The replayed result of one part (verdict, reason, defects) beside the stored one."""
    return await replays.result(replay_id, job_id)

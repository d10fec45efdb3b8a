"""Results: by job, by part, paged lists, artifacts, acknowledgement."""

from __future__ import annotations

import asyncio
from typing import Literal

from fastapi import APIRouter, Query
from fastapi.responses import FileResponse

from station.api.deps import Operator, StationDep
from station.artifacts import ARTIFACT_KINDS, render_png
from station.errors import NotFoundError

router = APIRouter(prefix="/api/v1/results", tags=["results"])


@router.get("", operation_id="list_results")
async def list_results(
    station: StationDep, caller: Operator,
    part_id: str | None = None, recipe_id: str | None = None,
    verdict: Literal["OK", "NOK"] | None = None,
    limit: int = Query(50, ge=1, le=500),
    before: int | None = Query(None, ge=0, le=2**63 - 1,
                               description="page cursor: 'next' of the previous page"),
) -> dict:
    """Newest first; pass ``before=<next>`` for the next page."""
    items = await asyncio.to_thread(station.store.list_results, part_id=part_id,
                                    recipe_id=recipe_id, verdict=verdict, limit=limit,
                                    before_seq=before)
    nxt = items[-1]["seq"] if len(items) == limit else None
    return {"items": items, "next": nxt}


@router.get("/{job_id}", operation_id="get_result")
async def get_result(job_id: str, station: StationDep, caller: Operator) -> dict:
    """``result_state`` (Processing, Completed, Aborted, Failed) and ``content``."""
    return await station.result(job_id)


@router.get("/{job_id}/artifacts/{name}", operation_id="get_artifact")
async def get_artifact(job_id: str, name: str, station: StationDep,
                       caller: Operator) -> FileResponse:
    """``score.png`` (pseudo colours, defects outlined; rendered on the first request),
    ``score.npy`` (exact float32 scores), ``overlay.npz`` (mask, labels), ``raw.npz``."""
    if name not in ARTIFACT_KINDS:
        raise NotFoundError(f"unknown artifact {name!r}", device="results",
                            hint=f"one of {sorted(ARTIFACT_KINDS)}")
    folder = station.store.artifact_dir(job_id)
    path = folder / name
    if name == "score.png" and not path.is_file() and (folder / "overlay.npz").is_file():
        path = await asyncio.to_thread(render_png, folder)  # first request renders it
    if not path.is_file():
        raise NotFoundError(f"job {job_id!r} has no {name}", device="results",
                            hint="artifacts expire after store.keep_artifacts_days")
    return FileResponse(path, media_type=ARTIFACT_KINDS[name])


@router.post("/{job_id}/acknowledge", operation_id="acknowledge_result")
async def acknowledge(job_id: str, station: StationDep, caller: Operator) -> dict:
    """An operator saw this result (recorded with who and when, audited)."""
    await station.result(job_id)
    await asyncio.to_thread(station.store.acknowledge, job_id, caller.who)
    await asyncio.to_thread(station.store.audit, caller.who, "result.acknowledge", job_id,
                            None, None)
    return await station.result(job_id)

"""Jobs: trigger an inspection (idempotent, bounded queue)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Header
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field

from station.api import models
from station.api.deps import JobsDep, Line

router = APIRouter(prefix="/api/v1/jobs", tags=["jobs"])


class JobCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    part_id: str = Field(min_length=1, max_length=200)
    recipe_id: str = Field(min_length=1, max_length=64)
    meas_id: str | None = Field(None, max_length=200)


@router.post("", operation_id="create_job", response_model=models.JobAccepted, status_code=202,
             responses={503: {"description": "queue full (Retry-After)"},
                        409: {"description": "wrong state or recipe not prepared"},
                        422: {"description": "invalid body or Idempotency-Key reused"}})
async def create_job(
    body: JobCreate, jobs: JobsDep, caller: Line,
    idempotency_key: Annotated[str | None, Header(max_length=200)] = None,
) -> JSONResponse:
    """Queue an inspection of ``part_id`` with ``recipe_id``; the result follows at
    ``GET /api/v1/results/{job_id}`` and as a ``ResultReady`` event."""
    job_id, created = await jobs.submit(body.model_dump(exclude_none=True),
                                        idempotency_key=idempotency_key, who=caller.who)
    return JSONResponse({"job_id": job_id, "part_id": body.part_id, "replayed": not created},
                        status_code=202, headers={"Location": f"/api/v1/results/{job_id}"})

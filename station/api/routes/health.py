"""Open endpoints for orchestration: liveness, readiness, Prometheus metrics."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse, PlainTextResponse

from station.api import models
from station.api.deps import MetricsDep, RigDep

router = APIRouter(tags=["health"])


@router.get("/health", operation_id="health", response_model=models.Health)
async def health() -> dict:
    """The process answers (liveness)."""
    return {"status": "ok"}


@router.get("/ready", operation_id="ready", response_model=models.Ready)
async def ready(rig: RigDep) -> JSONResponse:
    """200 once devices are connected and kernels warmed; 503 with the reason before
    (``"warming": true`` while the start-up connects devices and warms kernels)."""
    body = rig.readiness()
    return JSONResponse(body, status_code=200 if body["ready"] else 503)


@router.get("/metrics", operation_id="metrics", response_class=PlainTextResponse)
async def metrics(metrics: MetricsDep) -> PlainTextResponse:
    """Prometheus text exposition: jobs, verdicts, cycle times, device errors, state."""
    return PlainTextResponse(metrics.render(),
                             media_type="text/plain; version=0.0.4")

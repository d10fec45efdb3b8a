"""Open endpoints for orchestration: liveness, readiness, Prometheus metrics."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse, PlainTextResponse

from station.api.deps import StationDep

router = APIRouter(tags=["health"])


@router.get("/health", operation_id="health")
async def health() -> dict:
    """The process answers (liveness)."""
    return {"status": "ok"}


@router.get("/ready", operation_id="ready")
async def ready(station: StationDep) -> JSONResponse:
    """200 once devices are connected and kernels warmed; 503 with the reason before
    (``"warming": true`` while the start-up connects devices and warms kernels)."""
    body = {"ready": station.ready, "reason": station.ready_reason,
            "state": station.sm.state.value}
    if station.warming:
        body["warming"] = True
    return JSONResponse(body, status_code=200 if station.ready else 503)


@router.get("/metrics", operation_id="metrics", response_class=PlainTextResponse)
async def metrics(station: StationDep) -> PlainTextResponse:
    """Prometheus text exposition: jobs, verdicts, cycle times, device errors, state."""
    return PlainTextResponse(station.metrics.render(station),
                             media_type="text/plain; version=0.0.4")

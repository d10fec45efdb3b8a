"""Server-sent events: StateChanged, AcquisitionDone, ResultReady, RecipePrepared, ..."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Header, Query, Request
from fastapi.responses import StreamingResponse

from station.api import models
from station.api.deps import NotifierDep, Operator

router = APIRouter(prefix="/api/v1", tags=["events"])


@router.get("/events", operation_id="events")
async def events(
    request: Request, notifier: NotifierDep, caller: Operator,
    types: str | None = Query(None, description="comma-separated event types"),
    last_event_id: Annotated[int | None, Header()] = None,
    heartbeat_s: float = Query(15.0, gt=0, le=300),
) -> StreamingResponse:
    """``text/event-stream``; reconnect with ``Last-Event-ID`` to get what was missed."""
    wanted = {t.strip() for t in types.split(",")} if types else None

    async def gen():
        async for chunk in notifier.events.stream(after=last_event_id or 0, types=wanted,
                                                  heartbeat_s=heartbeat_s,
                                                  stop=notifier.closing):
            if await request.is_disconnected():
                break
            yield chunk

    return StreamingResponse(gen(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache"})


@router.get("/events/recent", operation_id="recent_events", response_model=models.Items)
async def recent(notifier: NotifierDep, caller: Operator, after: int = 0) -> dict:
    """The bounded event history as JSON (polling clients)."""
    return {"items": [e.to_dict() for e in notifier.events.history(after)]}

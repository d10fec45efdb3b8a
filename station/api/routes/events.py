"""Server-sent events: StateChanged, AcquisitionDone, ResultReady, RecipePrepared, ..."""

from __future__ import annotations

import asyncio
import contextlib
from typing import Annotated

from fastapi import APIRouter, Header, Query, Request
from fastapi.responses import StreamingResponse

from station.api import models
from station.api.deps import AccessDep, NotifierDep, Operator

router = APIRouter(prefix="/api/v1", tags=["events"])


@router.get("/events", operation_id="events")
async def events(
    request: Request, notifier: NotifierDep, access: AccessDep, caller: Operator,
    types: str | None = Query(None, description="comma-separated event types"),
    last_event_id: Annotated[int | None, Header()] = None,
    heartbeat_s: float = Query(15.0, gt=0, le=300),
) -> StreamingResponse:
    """``text/event-stream``; reconnect with ``Last-Event-ID`` to get what was missed.

    The stream ends when its token is revoked (at once), expires or loses the role
    (checked every ``auth.session_recheck_s``); its last line is then a comment
    ``: session ended: <reason>`` and a reconnect with the same token gets 401/403."""
    wanted = {t.strip() for t in types.split(",")} if types else None
    session = access.sessions.open(
        kind="sse", client=request.client.host if request.client else "unknown",
        needed="operator", token_id=caller.token_id,
        authorization=request.headers.get("authorization"))

    async def gen():
        chunks = notifier.events.stream(after=last_event_id or 0, types=wanted,
                                        heartbeat_s=heartbeat_s, stop=notifier.closing)
        watch = asyncio.ensure_future(access.sessions.watch(session))
        try:
            while True:
                nxt = asyncio.ensure_future(anext(chunks))
                done, _ = await asyncio.wait({nxt, watch},
                                             return_when=asyncio.FIRST_COMPLETED)
                if nxt not in done:  # the session ended (revoked, expired, role)
                    nxt.cancel()
                    with contextlib.suppress(asyncio.CancelledError, StopAsyncIteration):
                        await nxt
                    yield f": session ended: {watch.result()}\n\n"
                    break
                try:
                    chunk = nxt.result()
                except StopAsyncIteration:
                    break
                if await request.is_disconnected():
                    break
                yield chunk
        finally:
            watch.cancel()
            access.sessions.close(session)
            await chunks.aclose()

    return StreamingResponse(gen(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache"})


@router.get("/events/recent", operation_id="recent_events", response_model=models.Items)
async def recent(notifier: NotifierDep, caller: Operator, after: int = 0) -> dict:
    """The bounded event history as JSON (polling clients)."""
    return {"items": [e.to_dict() for e in notifier.events.history(after)]}

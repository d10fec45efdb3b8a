"""Event bus: state changes, acquisition done, result ready — to SSE clients and webhooks.

Each event gets a monotonically increasing ``id`` (``evt_<n>`` in webhooks, the
SSE ``id:`` line), so a reconnecting SSE client sends ``Last-Event-ID`` and
gets what it missed from a bounded history, and a webhook retry carries the
same id. A slow subscriber never blocks the station: its queue is bounded and
it loses the oldest events first (and can catch up from the history).
"""

from __future__ import annotations

import asyncio
import itertools
import json
import time
from collections import deque
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

__all__ = ["Event", "EventBus"]


@dataclass(frozen=True)
class Event:
    id: int
    type: str
    data: dict[str, Any]
    ts: float

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "type": self.type, "ts": self.ts, "data": self.data}

    def sse(self) -> str:
        return f"id: {self.id}\nevent: {self.type}\ndata: {json.dumps(self.data)}\n\n"


class EventBus:
    def __init__(self, *, history: int = 256, subscriber_queue: int = 256) -> None:
        self._ids = itertools.count(1)
        self._history: deque[Event] = deque(maxlen=history)
        self._subscribers: set[asyncio.Queue[Event]] = set()
        self._queue_size = subscriber_queue

    def publish(self, type_: str, **data: Any) -> Event:
        event = Event(next(self._ids), type_, data, time.time())
        self._history.append(event)
        for q in list(self._subscribers):
            if q.full():
                q.get_nowait()  # drop the oldest: a slow client must not stall the station
            q.put_nowait(event)
        return event

    def history(self, after: int = 0) -> list[Event]:
        return [e for e in self._history if e.id > after]

    def subscribe(self) -> asyncio.Queue[Event]:
        q: asyncio.Queue[Event] = asyncio.Queue(self._queue_size)
        self._subscribers.add(q)
        return q

    def unsubscribe(self, q: asyncio.Queue[Event]) -> None:
        self._subscribers.discard(q)

    async def stream(
        self, *, after: int = 0, types: set[str] | None = None, heartbeat_s: float = 15.0,
        stop: asyncio.Event | None = None,
    ) -> AsyncIterator[str]:
        """SSE text chunks: missed history after ``after``, then live events, with comment
        heartbeats; ends when ``stop`` is set (the setter publishes one more event to wake
        every stream)."""
        q = self.subscribe()
        try:
            for e in self.history(after):
                if types is None or e.type in types:
                    yield e.sse()
            while stop is None or not stop.is_set():
                try:
                    e = await asyncio.wait_for(q.get(), heartbeat_s)
                except TimeoutError:
                    yield ": keep-alive\n\n"
                    continue
                if e.id > after and (types is None or e.type in types):
                    yield e.sse()
                if stop is not None and stop.is_set():
                    break  # the publisher of the stop woke us with its last event
        finally:
            self.unsubscribe(q)

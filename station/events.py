"""Event bus: state changes, acquisition done, result ready — to SSE clients and webhooks.

Each event gets a monotonically increasing ``id`` (``evt_<n>`` in webhooks, the
SSE ``id:`` line), so a reconnecting SSE client sends ``Last-Event-ID`` and
gets what it missed from a bounded history, and a webhook retry carries the
same id. A slow subscriber never blocks the station: its queue is bounded and
it loses the oldest events first (and can catch up from the history).

Across restarts: :meth:`EventBus.use_store` takes ids from blocks reserved in the
results database (so they keep increasing after a restart or a crash, with a gap
at most), seeds the history with the latest durable events and, for a client
whose ``Last-Event-ID`` is older than the in-memory history, replays the durable
events (every ``ResultReady``) from the database first.

Durable events are *allocated* (:meth:`EventBus.allocate`), written to the
database, then *committed* (:meth:`EventBus.commit`); events published meanwhile
are held back until no lower id is outstanding, so subscribers always see ids in
increasing order and a client resuming from ``Last-Event-ID`` skips nothing.
"""

from __future__ import annotations

import asyncio
import bisect
import contextlib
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
    def __init__(self, *, history: int = 256, subscriber_queue: int = 256,
                 wait_for_store: bool = False) -> None:
        #: With ``wait_for_store``, events published before :meth:`use_store` are kept
        #: (unnumbered, unsent) and numbered from the store's block when it comes, so no
        #: id is handed out that a previous run of the station may have used.
        self._early: list[tuple[str, dict[str, Any], float]] | None = (
            [] if wait_for_store else None)
        self._next_id = 1
        self._reserved = float("inf")  # without a store: ids are not persisted
        self._store: Any = None
        self._block = 1000
        self._pending: set[int] = set()  # allocated ids not yet committed or cancelled
        self._held: list[Event] = []  # ready events waiting for a lower pending id
        self._history: deque[Event] = deque(maxlen=history)
        self._subscribers: set[asyncio.Queue[Event]] = set()
        self._queue_size = subscriber_queue

    def use_store(self, store: Any, *, block: int = 1000) -> None:
        """Take ids from ``store``'s reserved blocks and seed the history from it."""
        self._store, self._block = store, block
        first, last = store.reserve_event_ids(block)
        self._next_id, self._reserved = max(first, self._next_id), last
        for d in store.latest_events(self._history.maxlen or 256):
            if d["id"] < first:
                self._history.append(Event(d["id"], d["type"], d["data"], d["ts"]))
        early, self._early = self._early or [], None
        for type_, data, ts in early:
            self._ready(Event(self._new_id(), type_, data, ts))

    def _new_id(self) -> int:
        i = self._next_id
        self._next_id += 1
        if i > self._reserved:  # a rare, small write: one per ``block`` events
            first, last = self._store.reserve_event_ids(self._block)
            i, self._next_id, self._reserved = first, first + 1, last
        return i

    def publish(self, type_: str, **data: Any) -> Event | None:
        """Number and send an event (None while it waits for :meth:`use_store`)."""
        if self._early is not None:
            self._early.append((type_, data, time.time()))
            return None
        event = Event(self._new_id(), type_, data, time.time())
        self._ready(event)
        return event

    def allocate(self, type_: str, **data: Any) -> Event:
        """An event with its id, not yet published: persist it, then :meth:`commit`."""
        if self._early is not None:
            raise RuntimeError("durable event before the store is open")
        event = Event(self._new_id(), type_, data, time.time())
        self._pending.add(event.id)
        return event

    def commit(self, event: Event) -> None:
        self._pending.discard(event.id)
        self._ready(event)

    def cancel(self, event: Event) -> None:
        """An allocated event that will never be published (its id stays a gap)."""
        self._pending.discard(event.id)
        self._ready(None)

    def publish_existing(self, event: Event) -> None:
        """Publish an event that already has an id (e.g. persisted while the store opened)."""
        self._ready(event)

    def _ready(self, event: Event | None) -> None:
        if event is not None:
            bisect.insort(self._held, event, key=lambda e: e.id)
        low = min(self._pending) if self._pending else None
        while self._held and (low is None or self._held[0].id < low):
            self._emit(self._held.pop(0))

    def _emit(self, event: Event) -> None:
        self._history.append(event)
        for q in list(self._subscribers):
            if q.full():
                q.get_nowait()  # drop the oldest: a slow client must not stall the station
            q.put_nowait(event)

    def history(self, after: int = 0) -> list[Event]:
        return [e for e in self._history if e.id > after]

    async def _missed(self, after: int) -> list[Event]:
        """What a client that saw ``after`` missed: durable events older than the in-memory
        history from the store, then the history."""
        mem = self.history(after)
        out: list[Event] = []
        if self._store is not None and after > 0 and (not mem or mem[0].id > after + 1):
            upto = mem[0].id if mem else self._next_id
            with contextlib.suppress(Exception):  # a store problem must not end the stream
                for d in await asyncio.to_thread(self._store.events_after, after, 1000):
                    if d["id"] < upto:
                        out.append(Event(d["id"], d["type"], d["data"], d["ts"]))
        return out + mem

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
            for e in await self._missed(after):
                if types is None or e.type in types:
                    yield e.sse()
                after = max(after, e.id)
            while stop is None or not stop.is_set():
                try:
                    e = await asyncio.wait_for(q.get(), heartbeat_s)
                except TimeoutError:
                    yield ": keep-alive\n\n"
                    continue
                if e.id > after and (types is None or e.type in types):
                    yield e.sse()
                after = max(after, e.id)
                if stop is not None and stop.is_set():
                    break  # the publisher of the stop woke us with its last event
            while not q.empty():  # stopped: what was published up to the stop still goes
                e = q.get_nowait()
                if e.id > after and (types is None or e.type in types):
                    yield e.sse()
                after = max(after, e.id)
        finally:
            self.unsubscribe(q)

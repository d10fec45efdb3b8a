"""Events out of the station: the SSE bus, the webhook senders and their durable outbox.

:class:`Notifier` is the one way a service announces something. An event a webhook
subscribes to is written to the outbox (in the results database) before it is sent, so
a crash loses none; a job's final ``ResultReady`` is stored in the same commit as the
result (:meth:`Notifier.close_result`). The webhook routes read the outbox through it.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from typing import Any

from station.errors import ConflictError
from station.events import EventBus
from station.line.webhooks import WebhookSender
from station.runtime.webhook_registry import EndpointRegistry
from station.settings import Settings, WebhookConfig
from station.store import Store
from station.store.durable import endpoint_keys, public_url

__all__ = ["Notifier"]

log = logging.getLogger("station")


class Notifier:
    """The event bus and the webhook senders of one station."""

    def __init__(self, settings: Settings, events: EventBus, store: Store, *,
                 http_transport: Any = None,
                 sleep: Callable[[float], Awaitable[None]] = asyncio.sleep) -> None:
        self.events, self.store = events, store
        self._transport, self._sleep = http_transport, sleep
        keys = endpoint_keys([str(w.url) for w in settings.webhooks])
        self.webhooks = [WebhookSender(w, store=store, key=k, transport=http_transport,
                                       sleep=sleep)
                         for w, k in zip(settings.webhooks, keys, strict=True)]
        #: endpoints added through the API (kept in var/webhooks.json)
        self.registry = EndpointRegistry(settings, self)
        for config, key in self.registry.load():
            if key not in self.keys():
                self.webhooks.append(self._sender(config, key))
        self._sync_endpoints()
        self._background: set[asyncio.Task] = set()  # durable events being written
        #: Set when the station begins to stop: event streams end so the server can drain.
        self.closing = asyncio.Event()

    def _sender(self, config: WebhookConfig, key: str) -> WebhookSender:
        return WebhookSender(config, store=self.store, key=key, transport=self._transport,
                             sleep=self._sleep)

    def _sync_endpoints(self) -> None:
        self.store.result_endpoints = [w.key for w in self.webhooks if w.wants("ResultReady")]

    def keys(self) -> list[str]:
        return [w.key for w in self.webhooks]

    def attach(self, config: WebhookConfig, key: str) -> None:
        """Start delivering to one more endpoint (registered through the API)."""
        sender = self._sender(config, key)
        self.webhooks.append(sender)  # in place: the metrics hold this list
        self._sync_endpoints()
        sender.start()

    async def detach(self, key: str) -> None:
        """Stop delivering to ``key``; its pending rows stay in the outbox."""
        for w in [w for w in self.webhooks if w.key == key]:
            self.webhooks.remove(w)
            self._sync_endpoints()
            await w.close()

    def publish(self, type_: str, **data: Any) -> None:
        """Publish an event; one a webhook subscribes to is persisted to the outbox first."""
        keys = tuple(w.key for w in self.webhooks if w.wants(type_))
        if not keys or not self.store.is_open:
            self.events.publish(type_, **data)
            return
        event = self.events.allocate(type_, **data)
        task = asyncio.get_running_loop().create_task(self._persist_event(event, keys))
        self._background.add(task)
        task.add_done_callback(self._background.discard)

    async def _persist_event(self, event: Any, keys: tuple[str, ...]) -> None:
        try:
            await asyncio.to_thread(self.store.persist_event, event, keys)
        except Exception:
            log.exception("could not queue event %s for the webhooks", event.id)
        finally:
            self.events.commit(event)
        self._notify(keys)

    def _notify(self, keys: Any = None) -> None:
        for w in self.webhooks:
            if keys is None or w.key in keys:
                w.notify()

    async def close_result(self, job_id: str, part_id: str | None, state: str,
                           verdict: str | None, reason: str | None,
                           content: dict[str, Any], *, recipe_id: str | None = None,
                           recipe_version: int | None = None) -> bool:
        """Store the final state with its one ``ResultReady`` (and its webhook deliveries) in
        one commit, then publish it; False when the job had been closed already."""
        defects = len(content.get("defects") or []) if state == "Completed" else None
        event = self.events.allocate("ResultReady", job_id=job_id, part_id=part_id,
                                     result_state=state, verdict=verdict, reason=reason,
                                     recipe_id=recipe_id, recipe_version=recipe_version,
                                     defect_count=defects)
        keys = tuple(self.store.result_endpoints)
        try:
            closed = await asyncio.to_thread(self.store.finish_job, job_id, state, verdict,
                                             reason, content, event=event, endpoints=keys)
        except BaseException:
            # Not committed (or cancelled while committing: then it is in the store, and
            # SSE clients get it from there when they resume).
            self.events.cancel(event)
            raise
        if not closed:
            self.events.cancel(event)
            return False
        self.events.commit(event)
        self._notify(keys)
        return True

    def start(self) -> None:
        for w in self.webhooks:
            w.start()

    def begin_close(self) -> None:
        """The server is about to stop: end event streams now (call on the loop)."""
        if not self.closing.is_set():
            self.closing.set()
            self.publish("StationStopping")

    async def close(self) -> None:
        """Drain the webhook outbox for a bounded time; what is left goes after the next
        start."""
        await asyncio.gather(*self._background, return_exceptions=True)
        drained = await asyncio.gather(*(w.drain(w.config.drain_s) for w in self.webhooks
                                         if w.running), return_exceptions=True)
        if any(d is not True for d in drained):
            log.warning("webhook deliveries still pending at stop; they resume at the next start")
        for w in self.webhooks:
            await w.close()

    # ------------------------------------------------------------------ the outbox (routes)
    async def summary(self, role: str) -> list[dict[str, Any]]:
        """Each endpoint with its pending/delivered/dead counts; below admin, the URL without
        credentials or query (they may hold keys)."""
        counts = await asyncio.to_thread(self.store.outbox_summary)
        return [{"endpoint": w.key if role == "admin" else public_url(w.key),
                 "events": list(w.config.events),
                 **counts.get(w.key, {"pending": 0, "delivered": 0, "dead": 0})}
                for w in self.webhooks]

    async def deliveries(self, **query: Any) -> list[dict[str, Any]]:
        return await asyncio.to_thread(self.store.outbox_list, **query)

    async def retry(self, delivery_id: int, who: str) -> None:
        """Put a dead delivery back in line (409 when it is not dead or does not exist)."""
        if delivery_id < 1 or delivery_id > 2**62 or not await asyncio.to_thread(
                self.store.outbox_retry, delivery_id):
            raise ConflictError(f"delivery {delivery_id} is not dead (or does not exist)",
                                device="webhooks",
                                hint="GET /api/v1/webhooks/deliveries?state=dead")
        await asyncio.to_thread(self.store.audit, who, "webhook.retry", str(delivery_id),
                                "dead", "pending")
        self._notify()

"""Webhooks to the MES, signed as Standard Webhooks (https://www.standardwebhooks.com).

Headers: ``webhook-id`` (stable per event, the same on every retry, so the MES
can de-duplicate), ``webhook-timestamp`` (Unix seconds of this attempt) and
``webhook-signature`` = ``v1,<base64 HMAC-SHA256(secret, f"{id}.{timestamp}.{body}")>``.
A secret written ``whsec_<base64>`` is base64-decoded first, as the spec says.

Delivery runs in one background task per endpoint with a bounded queue; a
failed attempt (network error, 5xx, 429) is retried with exponential back-off
up to ``max_attempts``; a 4xx other than 408/429 is final. Failures never
touch the inspection path.
"""

from __future__ import annotations

import asyncio
import base64
import hashlib
import hmac
import json
import logging
import time
from typing import Any

import httpx

from station.events import Event

__all__ = ["WebhookSender", "sign"]

log = logging.getLogger("station.webhooks")


def _secret_bytes(secret: str) -> bytes:
    if secret.startswith("whsec_"):
        return base64.b64decode(secret.removeprefix("whsec_"))
    return secret.encode()


def sign(secret: str, msg_id: str, timestamp: int, body: bytes) -> str:
    """The ``webhook-signature`` value for one delivery."""
    signed = f"{msg_id}.{timestamp}.".encode() + body
    digest = hmac.new(_secret_bytes(secret), signed, hashlib.sha256).digest()
    return "v1," + base64.b64encode(digest).decode()


class WebhookSender:
    """Delivers events of ``config.events`` to ``config.url``."""

    def __init__(self, config: Any, *, transport: httpx.AsyncBaseTransport | None = None,
                 sleep=asyncio.sleep, queue_size: int = 1000) -> None:
        self.config = config
        self._queue: asyncio.Queue[Event] = asyncio.Queue(queue_size)
        self._client = httpx.AsyncClient(transport=transport, timeout=config.timeout_s)
        self._sleep = sleep
        self._task: asyncio.Task | None = None
        self.delivered = 0
        self.failed = 0

    def start(self) -> None:
        self._task = asyncio.create_task(self._run(), name=f"webhook:{self.config.url}")

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
            self._task = None
        await self._client.aclose()

    def offer(self, event: Event) -> None:
        if event.type not in self.config.events:
            return
        if self._queue.full():
            log.warning("webhook queue for %s full; dropping %s", self.config.url, event.id)
            self.failed += 1
            return
        self._queue.put_nowait(event)

    async def drain(self) -> None:
        """Wait until every queued event was delivered or given up (tests, shutdown)."""
        await self._queue.join()

    async def _run(self) -> None:
        while True:
            event = await self._queue.get()
            try:
                await self._deliver(event)
            finally:
                self._queue.task_done()

    async def _deliver(self, event: Event) -> None:
        msg_id = f"evt_{event.id}_{int(event.ts * 1000)}"
        body = json.dumps({"type": event.type, "timestamp": event.ts, "data": event.data}).encode()
        cfg = self.config
        for attempt in range(cfg.max_attempts):
            ts = int(time.time())
            headers = {
                "content-type": "application/json",
                "webhook-id": msg_id,
                "webhook-timestamp": str(ts),
                "webhook-signature": sign(cfg.secret, msg_id, ts, body),
            }
            try:
                r = await self._client.post(str(cfg.url), content=body, headers=headers)
                if r.status_code < 300:
                    self.delivered += 1
                    return
                final = 400 <= r.status_code < 500 and r.status_code not in (408, 429)
                why = f"HTTP {r.status_code}"
            except httpx.HTTPError as exc:
                final, why = False, f"{type(exc).__name__}: {exc}"
            log.warning("webhook %s to %s attempt %d failed: %s", msg_id, cfg.url, attempt + 1,
                        why)
            if final:
                break
            if attempt + 1 < cfg.max_attempts:
                await self._sleep(cfg.backoff_s * 2**attempt)
        self.failed += 1

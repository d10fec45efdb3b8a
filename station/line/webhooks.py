"""Webhooks to the MES, signed as Standard Webhooks (https://www.standardwebhooks.com).

Headers: ``webhook-id`` (stable per event, the same on every retry, so the MES
can de-duplicate), ``webhook-timestamp`` (Unix seconds of this attempt) and
``webhook-signature`` = ``v1,<base64 HMAC-SHA256(secret, f"{id}.{timestamp}.{body}")>``.
A secret written ``whsec_<base64>`` is base64-decoded first, as the spec says.

Delivery goes through the durable outbox in the results database
(:mod:`station.store.durable`): a ``ResultReady`` is queued for every subscribed endpoint in
the same transaction that stores the result, so it is delivered at least once — after
a crash or a graceful stop, the pending rows are sent at the next start. One sender
task per endpoint takes that endpoint's oldest pending row (per-endpoint order; one
failing endpoint never holds up another). A failed attempt (network error, 5xx, 408,
429) is retried after ``min(backoff_max_s, backoff_s·2^attempt)`` seconds, shortened
by a random ``jitter`` fraction (so many stations do not retry in lockstep), up to
``max_attempts``; then — or at once after another 4xx — the row becomes ``dead``
(the dead-letter state, listed by ``GET /api/v1/webhooks/deliveries?state=dead``) and
the next row goes. Failures never touch the inspection path.

Body: ``{"type", "timestamp" (epoch seconds), "time" (the same, ISO 8601 UTC), "data"}``;
a ``ResultReady``'s data has the job, part, state, verdict, reason, recipe id and version
and ``defect_count``.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import datetime as dt
import hashlib
import hmac
import json
import logging
import random
import time
from typing import Any

import httpx

__all__ = ["WebhookSender", "sign"]

log = logging.getLogger("station.line.webhooks")


def _iso(t: float) -> str:
    text = dt.datetime.fromtimestamp(t, dt.UTC).isoformat(timespec="milliseconds")
    return text.replace("+00:00", "Z")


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
    """Delivers the outbox rows of ``key`` (one configured webhook) to ``config.url``."""

    def __init__(self, config: Any, *, store: Any = None, key: str | None = None,
                 transport: httpx.AsyncBaseTransport | None = None, sleep=asyncio.sleep,
                 rng: random.Random | None = None) -> None:
        self.config = config
        self.store = store
        self.key = key or str(config.url)
        self._client = httpx.AsyncClient(transport=transport, timeout=config.timeout_s)
        self._sleep = sleep
        self._rng = rng or random.Random()
        self._wake = asyncio.Event()
        self._idle = asyncio.Event()
        self._task: asyncio.Task | None = None
        self.delivered = 0
        self.failed = 0  # deliveries given up (dead-lettered)

    def start(self) -> None:
        self._wake.set()  # rows left from before the start
        self._task = asyncio.create_task(self._run(), name=f"webhook:{self.config.url}")

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
            self._task = None
        await self._client.aclose()

    @property
    def running(self) -> bool:
        return self._task is not None and not self._task.done()

    def wants(self, event_type: str) -> bool:
        return event_type in self.config.events

    def notify(self) -> None:
        """A row for this endpoint was committed: look again."""
        self._idle.clear()
        self._wake.set()

    async def drain(self, timeout_s: float | None = None) -> bool:
        """Wait until no row of this endpoint is pending (or ``timeout_s``); True if none is."""
        try:
            async with asyncio.timeout(timeout_s):
                while await asyncio.to_thread(self.store.outbox_count, self.key) > 0:
                    self._idle.clear()
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(self._idle.wait(), 0.5)
        except TimeoutError:
            return False
        return True

    def backoff(self, attempt: int) -> float:
        """Seconds before attempt ``attempt + 1`` (after ``attempt`` failures, from 0)."""
        cfg = self.config
        base = min(cfg.backoff_max_s, cfg.backoff_s * 2 ** attempt)
        return base * (1.0 - cfg.jitter * self._rng.random())

    async def _run(self) -> None:
        while True:
            await self._wake.wait()
            self._wake.clear()
            while True:
                try:
                    row = await asyncio.to_thread(self.store.outbox_head, self.key)
                except Exception:  # the store is closing or failing: try again later
                    log.exception("webhook outbox of %s unreadable", self.config.url)
                    await asyncio.sleep(1.0)
                    continue
                if row is None:
                    self._idle.set()
                    break
                try:
                    await self._deliver(row)
                except Exception:  # recording failed (store closing?): the row stays pending
                    log.exception("webhook delivery %s to %s interrupted", row["id"],
                                  self.config.url)
                    await asyncio.sleep(1.0)

    async def _deliver(self, row: dict[str, Any]) -> None:
        """Attempt ``row`` until it is delivered or dead; every attempt is recorded."""
        msg_id = f"evt_{row['event_id']}_{int(row['ts'] * 1000)}"
        body = json.dumps({"type": row["type"], "timestamp": row["ts"],
                           "time": _iso(row["ts"]), "data": row["data"]}).encode()
        cfg = self.config
        attempts = row["attempts"]
        wait = row["next_attempt_at"] - time.time()
        if wait > 0:  # a back-off interrupted by a restart
            await self._sleep(wait)
        while True:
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
                    await asyncio.to_thread(self.store.outbox_record, row["id"],
                                            state="delivered", attempts=attempts + 1,
                                            next_attempt_at=time.time(), error=None)
                    self.delivered += 1
                    return
                final = 400 <= r.status_code < 500 and r.status_code not in (408, 429)
                why = f"HTTP {r.status_code}"
            except httpx.HTTPError as exc:
                final, why = False, f"{type(exc).__name__}: {exc}"
            attempts += 1
            log.warning("webhook %s to %s attempt %d failed: %s", msg_id, cfg.url, attempts,
                        why)
            if final or attempts >= cfg.max_attempts:
                await asyncio.to_thread(self.store.outbox_record, row["id"], state="dead",
                                        attempts=attempts, next_attempt_at=time.time(),
                                        error=why)
                self.failed += 1
                log.error("webhook %s to %s dead-lettered after %d attempts: %s", msg_id,
                          cfg.url, attempts, why)
                return
            delay = self.backoff(attempts - 1)
            await asyncio.to_thread(self.store.outbox_record, row["id"], state="pending",
                                    attempts=attempts, next_attempt_at=time.time() + delay,
                                    error=why)
            await self._sleep(delay)

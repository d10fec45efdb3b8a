"""Webhook endpoints an admin registers at run time (``/api/v1/webhooks/endpoints``).

Besides the ``webhooks:`` of station.yaml (fixed until a restart), an admin can add and
remove endpoints through the API. Each is validated as the settings validate a webhook
(:class:`station.settings.WebhookConfig`), its URL checked by
:func:`station.line.webhook_targets.check_target` (no loopback or link-local target
unless ``webhook_local_targets``), kept in ``<var>/webhooks.json`` (mode 0600: it holds
the secrets) and started at once; at the next start it comes back with the configured
ones. Its outbox key is its URL, so a URL is registered once.
"""

from __future__ import annotations

import asyncio
import json
import os
import secrets
import time
from pathlib import Path
from typing import Any, Protocol

from pydantic import ValidationError

from station.errors import ConflictError, InvalidRequestError, NotFoundError
from station.line.webhook_targets import check_target
from station.settings import Settings, WebhookConfig

__all__ = ["EndpointRegistry"]

#: how long the URL's host may take to resolve
RESOLVE_TIMEOUT_S = 5.0


class _Senders(Protocol):
    def attach(self, config: WebhookConfig, key: str) -> None: ...
    async def detach(self, key: str) -> None: ...
    def keys(self) -> list[str]: ...


class EndpointRegistry:
    """The API-registered endpoints of one station (their file and their senders)."""

    def __init__(self, settings: Settings, senders: _Senders) -> None:
        self.settings, self._senders = settings, senders
        self.path = Path(settings.var_dir) / "webhooks.json"
        self._items: list[dict[str, Any]] = []

    def load(self) -> list[tuple[WebhookConfig, str]]:
        """The stored endpoints as ``(config, key)`` (at start, before the senders run)."""
        if self.path.is_file():
            self._items = json.loads(self.path.read_text())["items"]
        return [(WebhookConfig.model_validate(i["config"]), i["config"]["url"])
                for i in self._items]

    def listing(self) -> list[dict[str, Any]]:
        """Registered endpoints without their secrets."""
        return [{"id": i["id"], "url": i["config"]["url"],
                 "events": list(i["config"].get("events", ("ResultReady",))),
                 "created_at": i["created_at"], "created_by": i["created_by"]}
                for i in self._items]

    async def add(self, body: dict[str, Any], who: str) -> dict[str, Any]:
        """Validate, store and start an endpoint; 422 for a bad or refused URL, 409 for a
        URL already in use."""
        try:
            config = WebhookConfig.model_validate(body)
        except ValidationError as exc:
            raise InvalidRequestError(f"invalid webhook: {exc.errors()[0]['msg']}",
                                      device="webhooks") from None
        url = str(config.url)
        try:
            await asyncio.wait_for(asyncio.to_thread(
                check_target, url, allow_local=self.settings.webhook_local_targets),
                RESOLVE_TIMEOUT_S)
        except ValueError as exc:
            raise InvalidRequestError(str(exc), device="webhooks",
                                      hint="an address the MES listens on") from None
        except TimeoutError:
            raise InvalidRequestError(f"webhook host of {url!r} did not resolve in "
                                      f"{RESOLVE_TIMEOUT_S:g} s", device="webhooks") from None
        if url in self._senders.keys():
            raise ConflictError(f"a webhook to {url} exists already", device="webhooks",
                                hint="DELETE it first (GET /api/v1/webhooks/endpoints)")
        item = {"id": "wh_" + secrets.token_hex(6), "created_at": time.time(),
                "created_by": who, "config": config.model_dump(mode="json")}
        await asyncio.to_thread(self._save, [*self._items, item])
        self._items.append(item)
        self._senders.attach(config, url)
        return self.listing()[-1]

    async def remove(self, endpoint_id: str) -> dict[str, Any]:
        """Stop and forget a registered endpoint (its outbox rows stay, listed)."""
        found = [i for i in self._items if i["id"] == endpoint_id]
        if not found:
            raise NotFoundError(f"no registered webhook {endpoint_id!r}", device="webhooks",
                                hint="GET /api/v1/webhooks/endpoints (the ones in "
                                     "station.yaml change there)")
        shown = next(e for e in self.listing() if e["id"] == endpoint_id)
        rest = [i for i in self._items if i["id"] != endpoint_id]
        await asyncio.to_thread(self._save, rest)
        self._items = rest
        await self._senders.detach(found[0]["config"]["url"])
        return shown

    def _save(self, items: list[dict[str, Any]]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            json.dump({"items": items}, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)

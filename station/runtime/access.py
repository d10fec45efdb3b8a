"""Who may do what: the token checker and the API tokens (create, list, revoke).

The :class:`~station.auth.Authenticator` is built when the station starts (it reads the
tokens from the store); the API serves only after that.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

from drivers.errors import StationError
from station.auth import Authenticator
from station.errors import NotFoundError
from station.runtime.sessions import LiveSessions
from station.settings import Settings
from station.store import Store

__all__ = ["AccessService"]


class AccessService:
    """The bearer tokens of one station."""

    def __init__(self, settings: Settings, store: Store) -> None:
        self.settings, self.store = settings, store
        #: The token checker; None until :meth:`start` (OPC UA checks its users with it).
        self.auth: Authenticator | None = None
        #: Open long-lived sessions (SSE streams): ended on revoke, expiry, role change.
        self.sessions = LiveSessions(lambda a: self.authenticator.revalidate(a),
                                     store.audit, recheck_s=settings.auth.session_recheck_s)

    def start(self) -> None:
        self.auth = Authenticator.from_settings(self.settings, self.store)

    @property
    def authenticator(self) -> Authenticator:
        """The token checker, set by ``start`` (the API serves only after it)."""
        if self.auth is None:
            raise StationError("the station has not started yet", device="station",
                               code="not_ready", hint="retry when /ready answers 200")
        return self.auth

    async def caller(self, authorization: str | None, needed: str,
                     client: str) -> tuple[str, str | None]:
        """``(role, token_id)`` of the caller; 401/403/429 in the station's error shape.
        Admin and static tokens are checked on the loop, an API token in a thread (its
        store lookup)."""
        auth = self.authenticator
        identity = auth.identify_local(authorization, client)
        if identity is None:
            identity = await asyncio.to_thread(auth.identify, authorization, client)
        return auth.check_role(identity, needed)

    async def create(self, role: str, label: str | None, expires_in_s: float | None,
                     who: str) -> dict[str, Any]:
        """Issue a token; the secret is in this answer only (the store keeps its SHA-256)."""
        auth = self.authenticator
        token = auth.new_token()
        ttl = expires_in_s
        if ttl is None and auth.token_ttl_days is not None:
            ttl = auth.token_ttl_days * 86400
        expires_at = None if ttl is None else time.time() + ttl
        rec = await asyncio.to_thread(self.store.add_token, token, role, label, who,
                                      expires_at=expires_at)
        await asyncio.to_thread(self.store.audit, who, "token.create", rec["id"], None,
                                {"role": role, "label": label, "expires_at": expires_at})
        return {"token": token, "role": role, "label": label, "id": rec["id"],
                "expires_at": expires_at}

    async def list(self, *, revoked: bool) -> list[dict[str, Any]]:
        return await asyncio.to_thread(self.store.list_tokens, include_revoked=revoked)

    async def revoke(self, token_id: str, who: str) -> dict[str, Any]:
        """Revoke a token (audited); revoking a revoked token answers the record unchanged."""
        rec = await asyncio.to_thread(self.store.revoke_token, token_id, who)
        if rec is None:
            raise NotFoundError(f"no token {token_id!r}", device="auth",
                                hint="GET /api/v1/tokens lists them")
        await asyncio.to_thread(self.store.audit, who, "token.revoke", token_id, None,
                                {"revoked_at": rec["revoked_at"], "role": rec["role"],
                                 "label": rec["label"]})
        await self.sessions.end_token(token_id)
        return rec

"""Live sessions of a token (open SSE streams): revocation, expiry and role changes reach
them, not only the next request.

A long-lived connection authenticates once, at connect. :class:`LiveSessions` keeps one
record per open session with the token it was opened with, and ends it

- at once when that token is revoked (:meth:`LiveSessions.end_token`, called by
  ``DELETE /api/v1/tokens/{id}``);
- at the next check, every ``auth.session_recheck_s`` (5 s), when the token is no longer
  accepted (expired, revoked behind the API's back) or its role no longer allows what
  the session needs.

Each end is audited (``session.end``, target the token id, with the session's kind, the
client and the reason). The client's reconnect then gets 401 (or 403) as every request
does. The line interfaces (OPC UA) may use the same registry for their sessions.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from drivers.errors import StationError
from station.auth import role_at_least

__all__ = ["LiveSessions", "Session"]

log = logging.getLogger("station.auth")


@dataclass(eq=False)
class Session:
    kind: str  # "sse", ...
    client: str
    needed: str  # the role the session needs
    token_id: str | None  # API token id; None for the admin or a static token
    tag: str  # token id or a short hash: the audit target
    authorization: str | None = field(repr=False, default=None)
    ended: asyncio.Event = field(default_factory=asyncio.Event)
    reason: str | None = None


class LiveSessions:
    """The open sessions of one station and the checks that end them."""

    def __init__(self, identify: Callable[[str | None], tuple[str, str | None] | None],
                 audit: Callable[..., Any], *, recheck_s: float = 5.0) -> None:
        #: ``identify(authorization)``: ``(role, token id)`` of a still-valid token, None
        #: when it is not (blocking: may read the store; never counts a failure).
        self._identify = identify
        self._audit = audit
        self.recheck_s = recheck_s
        self._open: set[Session] = set()
        self.ended_total = 0

    def open(self, *, kind: str, client: str, needed: str, token_id: str | None,
             authorization: str | None) -> Session:
        tag = token_id or hashlib.sha256((authorization or "").encode()).hexdigest()[:8]
        s = Session(kind, client, needed, token_id, tag, authorization)
        self._open.add(s)
        return s

    def close(self, session: Session) -> None:
        self._open.discard(session)

    def __len__(self) -> int:
        return len(self._open)

    async def end(self, session: Session, reason: str) -> None:
        if session.ended.is_set():
            return
        session.reason = reason
        session.ended.set()
        self._open.discard(session)
        self.ended_total += 1
        log.info("ended %s session of %s (%s): %s", session.kind, session.tag,
                 session.client, reason)
        with contextlib.suppress(Exception):  # the audit must not keep the session open
            await asyncio.to_thread(self._audit, "station", "session.end", session.tag,
                                    None, {"kind": session.kind, "client": session.client,
                                           "reason": reason})

    async def end_token(self, token_id: str, reason: str = "token revoked") -> int:
        """End every open session of ``token_id``; how many."""
        hit = [s for s in self._open if s.token_id == token_id]
        for s in hit:
            await self.end(s, reason)
        return len(hit)

    async def recheck(self, session: Session) -> None:
        """End ``session`` if its token is no longer accepted for what it needs."""
        try:
            found = await asyncio.to_thread(self._identify, session.authorization)
        except StationError:
            found = None
        if found is None:
            await self.end(session, "token no longer valid (revoked or expired)")
        elif not role_at_least(found[0], session.needed):
            await self.end(session, f"role changed to {found[0]!r}; needs {session.needed!r}")

    async def watch(self, session: Session) -> str:
        """Return (the reason) when ``session`` ends; rechecks it every ``recheck_s``."""
        while not session.ended.is_set():
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(session.ended.wait(), self.recheck_s)
            if not session.ended.is_set():
                await self.recheck(session)
        return session.reason or "ended"

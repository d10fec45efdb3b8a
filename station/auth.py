"""Bearer tokens with roles: operator (read, acknowledge) < line (run jobs) < admin
(recipes, configuration, tokens).

The admin token comes from ``STATION_ADMIN_TOKEN`` (or ``admin_token`` in the
settings; at least 16 characters — use 32 random bytes, e.g.
``python -c "import secrets; print(secrets.token_urlsafe(32))"``); otherwise one is
generated on first run, stored in ``var/admin_token`` (mode 0600, so the operator can
read it) and printed once. Further tokens are created by an admin through the API
(``POST /api/v1/tokens``), kept only as SHA-256 hashes in the store
(:mod:`station.tokens`), expire after ``auth.token_ttl_days`` unless told otherwise and
are revoked with ``DELETE /api/v1/tokens/{id}``; static ones may be listed in
``auth.tokens`` of the settings. The station keeps only hashes of the admin and static
tokens in memory too, and compares in constant time.

Failed authentications (a token presented but unknown, expired or revoked) are
counted per client address: after ``auth.max_failures`` within
``auth.failure_window_s`` every request from that address answers 429 with
``Retry-After`` until the window has passed.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import sys
import time
from collections import OrderedDict, deque
from pathlib import Path

from drivers.errors import StationError
from station import tokens
from station.errors import RetryLaterError

__all__ = ["ADMIN_TOKEN_MIN_LENGTH", "ROLES", "AuthError", "Authenticator", "FailureLimiter",
           "ForbiddenError", "TooManyFailuresError", "role_at_least"]

#: The shortest admin token accepted (``STATION_ADMIN_TOKEN`` / ``admin_token``).
ADMIN_TOKEN_MIN_LENGTH = 16

ROLES = ("operator", "line", "admin")


def role_at_least(role: str, needed: str) -> bool:
    return ROLES.index(role) >= ROLES.index(needed)


class AuthError(StationError):
    status_code = 401
    default_code = "unauthorized"


class ForbiddenError(StationError):
    status_code = 403
    default_code = "forbidden"


class TooManyFailuresError(AuthError, RetryLaterError):
    status_code = 429
    default_code = "too_many_auth_failures"

    def __init__(self, failures: int, retry_after_s: int) -> None:
        super().__init__(f"{failures} failed authentications from this address", retry_after_s,
                         device="auth", then=" with a valid token")


class FailureLimiter:
    """Failed authentications per client address in a sliding window (bounded memory)."""

    def __init__(self, max_failures: int, window_s: float, *, max_clients: int = 10_000,
                 clock=time.monotonic) -> None:
        self.max_failures, self.window_s = max_failures, window_s
        self._max_clients = max_clients
        self._clock = clock
        self._seen: OrderedDict[str, deque[float]] = OrderedDict()

    def _recent(self, client: str) -> deque[float] | None:
        q = self._seen.get(client)
        if q is None:
            return None
        horizon = self._clock() - self.window_s
        while q and q[0] <= horizon:
            q.popleft()
        if not q:
            del self._seen[client]
            return None
        return q

    def check(self, client: str) -> None:
        """Raise :class:`TooManyFailuresError` while ``client`` is over the limit."""
        q = self._recent(client)
        if q is not None and len(q) >= self.max_failures:
            retry = max(1, int(q[0] + self.window_s - self._clock()) + 1)
            raise TooManyFailuresError(len(q), retry)

    def failed(self, client: str) -> None:
        q = self._recent(client)
        if q is None:
            q = self._seen[client] = deque(maxlen=self.max_failures)
            while len(self._seen) > self._max_clients:
                self._seen.popitem(last=False)
        self._seen.move_to_end(client)
        q.append(self._clock())


def _digest(token: str) -> bytes:
    return hashlib.sha256(token.encode()).digest()


class Authenticator:
    def __init__(self, *, admin_token: str, static: dict[str, str], store, enabled: bool = True,
                 limiter: FailureLimiter | None = None, token_ttl_days: float | None = None):
        if len(admin_token) < ADMIN_TOKEN_MIN_LENGTH:
            raise ValueError(f"the admin token has {len(admin_token)} characters; it needs at "
                             f"least {ADMIN_TOKEN_MIN_LENGTH} (STATION_ADMIN_TOKEN / "
                             "admin_token); use e.g. 32 random bytes, base64")
        self._admin = _digest(admin_token)
        self._static = [(_digest(t), role) for t, role in static.items()]
        self._store = store
        self.enabled = enabled
        self.limiter = limiter or FailureLimiter(20, 60.0)
        self.token_ttl_days = token_ttl_days

    @classmethod
    def from_settings(cls, settings, store) -> Authenticator:
        token = settings.admin_token or os.environ.get("STATION_ADMIN_TOKEN")
        if not token:
            token = _first_run_token(Path(settings.var_dir) / "admin_token")
        a = settings.auth
        return cls(admin_token=token, static=a.tokens, store=store, enabled=a.enabled,
                   limiter=FailureLimiter(a.max_failures, a.failure_window_s),
                   token_ttl_days=a.token_ttl_days)

    def identify(self, authorization: str | None, client: str = "unknown"
                 ) -> tuple[str, str | None]:
        """``(role, token id or None)`` of an ``Authorization: Bearer <token>`` header.

        Raises :class:`AuthError` (401), or :class:`TooManyFailuresError` (429) while
        ``client`` is over the failed-authentication limit.
        """
        local = self.identify_local(authorization, client)
        if local is not None:
            return local
        token = (authorization or "")[7:].strip()
        found = self._store.token_lookup(token) if token else None
        if found is None:
            self.limiter.failed(client)
            raise AuthError("unknown or revoked token (or expired)", device="auth",
                            hint="ask an admin for a token (POST /api/v1/tokens)")
        token_id, role = found
        return role, token_id

    def identify_local(self, authorization: str | None, client: str = "unknown"
                       ) -> tuple[str, str | None] | None:
        """:meth:`identify` for the tokens known without the store (auth disabled, the
        admin token, static tokens); ``None`` when only the store can tell (an API token).

        Never touches the database, so an async route can call it on the event loop and
        leave only store lookups to a thread. Raises as :meth:`identify` does.
        """
        if not self.enabled:
            return "admin", None
        if not authorization or not authorization.lower().startswith("bearer "):
            raise AuthError("missing bearer token", device="auth",
                            hint="send 'Authorization: Bearer <token>'")
        self.limiter.check(client)
        digest = _digest(authorization[7:].strip())
        if hmac.compare_digest(digest, self._admin):
            return "admin", None
        for known, role in self._static:
            if hmac.compare_digest(digest, known):
                return role, None
        return None

    def revalidate(self, authorization: str | None) -> tuple[str, str | None] | None:
        """``(role, token id)`` if the token is still accepted now, else None — for a
        session opened with it earlier (never counts a failure; may read the store)."""
        if not self.enabled:
            return "admin", None
        if not authorization or not authorization.lower().startswith("bearer "):
            return None
        token = authorization[7:].strip()
        digest = _digest(token)
        if hmac.compare_digest(digest, self._admin):
            return "admin", None
        for known, role in self._static:
            if hmac.compare_digest(digest, known):
                return role, None
        found = self._store.token_lookup(token) if token else None
        return None if found is None else (found[1], found[0])

    def role_of(self, authorization: str | None, client: str = "unknown") -> str:
        """The role of an ``Authorization: Bearer <token>`` header; raises :class:`AuthError`."""
        return self.identify(authorization, client)[0]

    def require(self, authorization: str | None, needed: str, client: str = "unknown") -> str:
        return self.require_caller(authorization, needed, client)[0]

    def require_caller(self, authorization: str | None, needed: str, client: str = "unknown"
                       ) -> tuple[str, str | None]:
        return self.check_role(self.identify(authorization, client), needed)

    @staticmethod
    def check_role(identity: tuple[str, str | None], needed: str) -> tuple[str, str | None]:
        """``identity`` (role, token id) if its role may do what ``needed`` allows."""
        role, token_id = identity
        if not role_at_least(role, needed):
            raise ForbiddenError(f"role {role!r} may not do this; it needs {needed!r}",
                                 device="auth")
        return role, token_id

    @staticmethod
    def new_token() -> str:
        return tokens.new_token()


def _first_run_token(path: Path) -> str:
    if path.is_file():
        return path.read_text().strip()
    path.parent.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(24)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(token + "\n")
    # Printed once, on the run that created it; later runs read the file.
    print(f"station: generated admin token (stored in {path}): {token}", file=sys.stderr,
          flush=True)
    return token

"""Bearer tokens with roles: operator (read, acknowledge) < line (run jobs) < admin
(recipes, configuration, tokens).

The admin token comes from ``STATION_ADMIN_TOKEN`` (or ``admin_token`` in the
settings); otherwise one is generated on first run, stored in
``var/admin_token`` (mode 0600) and printed once. Further tokens are created by
an admin through the API and kept hashed in the store; static ones may be
listed in ``auth.tokens`` of the settings. Comparison is constant-time.
"""

from __future__ import annotations

import hmac
import os
import secrets
import sys
from pathlib import Path

from drivers.errors import StationError

__all__ = ["ROLES", "AuthError", "Authenticator", "ForbiddenError", "role_at_least"]

ROLES = ("operator", "line", "admin")


def role_at_least(role: str, needed: str) -> bool:
    return ROLES.index(role) >= ROLES.index(needed)


class AuthError(StationError):
    status_code = 401
    default_code = "unauthorized"


class ForbiddenError(StationError):
    status_code = 403
    default_code = "forbidden"


class Authenticator:
    def __init__(self, *, admin_token: str, static: dict[str, str], store, enabled: bool = True):
        self.admin_token = admin_token
        self._static = dict(static)
        self._store = store
        self.enabled = enabled

    @classmethod
    def from_settings(cls, settings, store) -> Authenticator:
        token = settings.admin_token or os.environ.get("STATION_ADMIN_TOKEN")
        if not token:
            token = _first_run_token(Path(settings.var_dir) / "admin_token")
        return cls(admin_token=token, static=settings.auth.tokens, store=store,
                   enabled=settings.auth.enabled)

    def role_of(self, authorization: str | None) -> str:
        """The role of an ``Authorization: Bearer <token>`` header; raises :class:`AuthError`."""
        if not self.enabled:
            return "admin"
        if not authorization or not authorization.lower().startswith("bearer "):
            raise AuthError("missing bearer token", device="auth",
                            hint="send 'Authorization: Bearer <token>'")
        token = authorization[7:].strip()
        if hmac.compare_digest(token.encode(), self.admin_token.encode()):
            return "admin"
        for known, role in self._static.items():
            if hmac.compare_digest(token.encode(), known.encode()):
                return role
        role = self._store.token_role(token)
        if role is None:
            raise AuthError("unknown or revoked token", device="auth")
        return role

    def require(self, authorization: str | None, needed: str) -> str:
        role = self.role_of(authorization)
        if not role_at_least(role, needed):
            raise ForbiddenError(f"role {role!r} may not do this; it needs {needed!r}",
                                 device="auth")
        return role

    @staticmethod
    def new_token() -> str:
        return secrets.token_urlsafe(24)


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

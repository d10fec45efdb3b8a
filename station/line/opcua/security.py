"""Who may talk to the OPC UA server, and as whom: channel certificates and session users.

- :class:`CertificateTrust`: client *application* certificates must be in
  ``var/opcua/pki/trusted/``; an unknown one is refused and saved to ``pki/rejected/``
  for an admin to move (the trust list is reloaded when a certificate fails, so a moved
  file is trusted without a restart).
- :class:`SessionUsers`: a session's user is a user name + password where the password
  is a station bearer token (the admin token, an ``auth.tokens`` entry or one from
  ``POST /api/v1/tokens``; failures throttled per client — the channel's certificate
  thumbprint — like REST's per address), or an X509 user certificate
  listed in ``opcua.certificate_roles``, or — only with ``opcua.allow_anonymous`` —
  anonymous (``operator``). The user carries its station role (:class:`StationUser`) and,
  for an API token, what :meth:`SessionUsers.current_role` needs to check it again on every
  method call and every second for open sessions (revocation, expiry, a changed role).
- :class:`RequestRuleset` and :func:`current_user`: asyncua calls its permission ruleset
  for every request, in the connection's task, right before serving it; the ruleset
  records the session user in a ``ContextVar`` there, which the method handlers read
  (asyncua passes methods no session).
"""

from __future__ import annotations

import asyncio
import contextvars
import hashlib
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from asyncua import ua
from asyncua.common.utils import ServiceError
from asyncua.crypto import uacrypto
from asyncua.crypto.permission_rules import SimpleRoleRuleset, User, UserRole
from asyncua.crypto.truststore import TrustStore
from asyncua.crypto.validator import CertificateValidator, CertificateValidatorOptions
from asyncua.server.user_managers import UserManager

from drivers.errors import StationError

__all__ = ["CertificateTrust", "RequestRuleset", "SessionUsers", "StationUser", "current_user"]

log = logging.getLogger("station.line.opcua")

#: The session user of the request being served (set by :class:`RequestRuleset`).
_CURRENT_USER: contextvars.ContextVar[User | None] = contextvars.ContextVar(
    "opcua_user", default=None)


def current_user() -> User | None:
    """The session user of the OPC UA request being served (None outside a request)."""
    return _CURRENT_USER.get()


@dataclass
class StationUser(User):
    """An asyncua user with the station role (operator / line / admin) of its credentials."""

    station_role: str = "operator"
    #: The API token's id (None: admin, static or certificate users — never revoked).
    token_id: str | None = None
    #: The failure-limit key of the client (``opcua:<thumbprint>``).
    client: str = "opcua"
    #: The bearer token, kept in memory to check it again (never logged or shown).
    secret: str | None = field(default=None, repr=False, compare=False)


class RequestRuleset(SimpleRoleRuleset):
    """asyncua's role ruleset that also records the user of each request."""

    def check_validity(self, user, action_type_id, body):
        _CURRENT_USER.set(user)
        return super().check_validity(user, action_type_id, body)


class SessionUsers(UserManager):
    """asyncua user manager: station tokens as passwords, mapped certificates, anonymous."""

    def __init__(self, station: Any) -> None:
        self.station = station
        self.cfg = station.settings.opcua

    def get_user(self, iserver, username=None, password=None, certificate=None):
        # asyncua passes the secure channel's client certificate with every activation
        # (or the X509 user token's one): user name + password, when given, decide.
        thumb = hashlib.sha256(bytes(certificate)).hexdigest() if certificate else None
        if username is not None or password is not None:
            return self._password_user(username, password, f"opcua:{(thumb or 'none')[:32]}")
        if certificate is not None:
            digest = thumb or ""
            role = self.cfg.certificate_roles.get(digest)
            if role is not None:
                return StationUser(role=UserRole.User, name=f"cert-{digest[:12]}",
                                   station_role=role)
        if self.cfg.allow_anonymous:
            return StationUser(role=UserRole.User, name="anonymous", station_role="operator")
        log.warning("OPC UA: rejected a session without user name/password or a mapped "
                    "certificate (anonymous is off)")
        return None

    def _password_user(self, username, password, client: str):
        if isinstance(password, bytes):
            password = password.decode("utf-8", "replace")
        if not password or len(password) > 512:
            return None
        try:
            # Failures count per client application certificate (the secure channel's,
            # authenticated by the trust list): one client's wrong passwords never lock
            # another client out. (asyncua does not tell the peer address here.)
            role, token_id = self.station.auth.identify(f"Bearer {password}", client=client)
        except StationError as exc:  # AuthError, or too many failures (429 on REST)
            log.warning("OPC UA: rejected user %r from %s: %s", username, client, exc)
            return None
        name = (username or role)[:64]
        return StationUser(role=UserRole.User, name=name, station_role=role,
                           token_id=token_id, client=client,
                           secret=password if token_id is not None else None)

    async def current_role(self, user: Any) -> str | None:
        """The user's role *now*: an API token is looked up again (revoked, expired or
        re-issued with another role shows at once); None when it is no longer valid."""
        if not isinstance(user, StationUser):
            return getattr(user, "station_role", None)
        if user.secret is None:
            return user.station_role
        # Straight to the token table: a check of an open session is no failed login, so
        # it never counts against the client's failure budget.
        found = await asyncio.to_thread(self.station.store.token_lookup, user.secret)
        if found is None:
            return None
        token_id, role = found
        if token_id != user.token_id:
            return None
        return role


class CertificateTrust:
    """Trust list check of client application certificates; rejected ones are kept."""

    def __init__(self, pki: Path) -> None:
        self.trusted, self.rejected = pki / "trusted", pki / "rejected"
        for d in (self.trusted, self.rejected):
            d.mkdir(parents=True, exist_ok=True)
        opts = (CertificateValidatorOptions.EXT_VALIDATION | CertificateValidatorOptions.TRUSTED
                | CertificateValidatorOptions.PEER_CLIENT)
        self._opts = opts
        self._validator: CertificateValidator | None = None

    def _has_certificates(self) -> bool:
        return any(p.suffix.lower() in (".der", ".pem", ".crt", ".cer")
                   for p in self.trusted.iterdir() if p.is_file())

    async def _load(self) -> CertificateValidator | None:
        """The validator over ``trusted/``; None while it holds no certificate (asyncua's
        store cannot be built empty — a fresh install — and then nothing is trusted)."""
        if not self._has_certificates():
            return None
        store = TrustStore([self.trusted], [])
        await store.load()
        return CertificateValidator(self._opts, store)

    async def _check(self, cert, app_description) -> None:
        if self._validator is None:
            raise ua.UaError("no trusted client certificates (pki/trusted/ is empty)")
        await self._validator(cert, app_description)

    async def __call__(self, cert, app_description) -> None:
        if self._validator is None:
            self._validator = await self._load()
        try:
            await self._check(cert, app_description)
            return
        except ua.UaError:
            # The trust list may have grown since it was loaded (an admin moved a file).
            self._validator = await self._load()
        try:
            await self._check(cert, app_description)
        except ua.UaError as exc:
            der = uacrypto.der_from_x509(cert)
            name = hashlib.sha256(der).hexdigest()[:16]
            (self.rejected / f"{name}.der").write_bytes(der)
            log.warning("OPC UA: rejected client certificate %s (%s: %s); move it from %s to "
                        "%s to trust it", name, app_description.ApplicationUri, exc,
                        self.rejected, self.trusted)
            raise ServiceError(ua.StatusCodes.BadCertificateUntrusted) from exc

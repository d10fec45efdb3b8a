"""The station's OPC UA server: a ``VisionSystemType`` instance of OPC 40100-1.

:class:`OpcUaServer` starts and stops the asyncua server and wires its parts: the address
space (:mod:`station.line.opcua.address_space`: the official MachineVision nodeset and the
instance), the method
handlers (:mod:`station.line.opcua.methods`), the publishing of variables and events from the
station's event bus (:mod:`station.line.opcua.publish`) and who may connect
(:mod:`station.line.opcua.security`), connection limits (:mod:`station.line.opcua.limits`).
A housekeeping task re-reads the state once a second (readiness has no event) and closes
open sessions whose API token was revoked, expired or changed role (audited
``opcua.session.close``).

Every method is a call on the same :class:`~station.runtime.Station` the REST
routes use (state machine, recipe book, job queue); every variable is updated
from the station's event bus, so OPC UA, REST and the dashboard see one state.

Security: only ``Basic256Sha256`` with ``SignAndEncrypt``; the server's
certificate is generated into ``var/opcua/`` on first start; client application
certificates must be in ``var/opcua/pki/trusted/`` (unknown ones are saved to
``pki/rejected/`` for an admin to move) unless ``opcua.trust_any_client``.
Users: user name + password where the password is a station bearer token (the
admin token, an ``auth.tokens`` entry or one from ``POST /api/v1/tokens``) — the
token's role (operator < line < admin) is the session's role; or an X509 user
certificate listed in ``opcua.certificate_roles``. Anonymous sessions are
refused unless ``opcua.allow_anonymous`` (then they are ``operator``).
Reading and browsing need a session; methods check the role on every call:
GetRecipeListFiltered and the result methods need operator, job, state, recipe and safety
methods line — the same roles the REST routes ask for.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

from asyncua import ua

from station.events import Event
from station.line.opcua.address_space import NS_URI, AddressSpace, build
from station.line.opcua.certs import ensure_certificate
from station.line.opcua.limits import StationServer
from station.line.opcua.methods import Methods
from station.line.opcua.publish import Publisher
from station.line.opcua.security import CertificateTrust, RequestRuleset, SessionUsers, StationUser

__all__ = ["APP_URI", "NS_URI", "OpcUaServer", "StationUser"]

log = logging.getLogger("station.line.opcua")

APP_URI = "urn:lfinspect:station:opcua-server"


class OpcUaServer:
    """The station's OPC UA server (started and stopped by
    :class:`~station.line.lineio.LineInterfaces`)."""

    def __init__(self, station: Any, line: Any) -> None:
        self.station = station
        self.line = line
        self.cfg = station.settings.opcua
        self.server: StationServer | None = None
        self.space = AddressSpace()
        self.publisher = Publisher(station, line, self.space)
        self.users = SessionUsers(station)
        self.methods = Methods(station, line, self.publisher, self.users)
        self.methods.on_invalid = self.close_sessions_of
        self._housekeeping: asyncio.Task | None = None
        self.port: int | None = None
        self.endpoint = self.cfg.endpoint
        self.cert_path: Path | None = None

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        var = Path(self.station.settings.var_dir) / "opcua"
        url = urlparse(self.cfg.endpoint)
        host = url.hostname or "127.0.0.1"
        hosts = [h for h in (host, "localhost", socket.gethostname())
                 if h not in ("0.0.0.0", "::")]
        self.cert_path, key_path = ensure_certificate(
            var, name="station-server", app_uri=APP_URI, hosts=hosts)
        server = StationServer(user_manager=self.users)
        await server.init()
        server.configure_limits(max_connections=self.cfg.max_connections,
                                handshake_timeout_s=self.cfg.handshake_timeout_s)
        server.set_endpoint(self.cfg.endpoint)
        server.set_server_name("lfinspect light-field inspection station")
        await server.set_application_uri(APP_URI)
        server.product_uri = "urn:lfinspect:station"
        server.manufacturer_name = "lfinspect"
        await server.load_certificate(str(self.cert_path))
        await server.load_private_key(str(key_path))
        server.set_security_policy([ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt],
                                   permission_ruleset=RequestRuleset())
        tokens: list[type] = [ua.UserNameIdentityToken, ua.X509IdentityToken]
        if self.cfg.allow_anonymous:
            tokens.append(ua.AnonymousIdentityToken)
        server.set_identity_tokens(tokens)
        if not self.cfg.trust_any_client:
            server.set_certificate_validator(CertificateTrust(var / "pki"))
        self.server = server
        vs = await build(server, self.space, self.methods, mode=self.station.settings.mode)
        self.publisher.result_events = vs.result_events
        self.publisher.condition_events = vs.condition_events
        await server.start()
        listener = server.bserver._server if server.bserver is not None else None
        sockets = getattr(listener, "sockets", None) or []
        self.port = sockets[0].getsockname()[1] if sockets else url.port
        self.endpoint = f"opc.tcp://{host}:{self.port}"
        await self.publisher.refresh_all()
        self._housekeeping = asyncio.create_task(self._keep(), name="station:opcua-sessions")
        log.info("OPC UA server on %s (Basic256Sha256 SignAndEncrypt)", self.endpoint)

    async def stop(self) -> None:
        if self._housekeeping is not None:
            self._housekeeping.cancel()
            await asyncio.gather(self._housekeeping, return_exceptions=True)
            self._housekeeping = None
        if self.server is not None:
            server, self.server = self.server, None
            with contextlib.suppress(Exception):
                await server.stop()

    # ------------------------------------------------------------------ sessions
    def sessions(self) -> list[tuple[Any, StationUser]]:
        """``(connection, user)`` of every connection with an activated session."""
        out = []
        for conn in self.server.connections() if self.server is not None else []:
            session = getattr(conn.processor, "session", None)
            user = getattr(session, "user", None)
            if isinstance(user, StationUser) and session is not None and session.is_activated():
                out.append((conn, user))
        return out

    async def close_sessions_of(self, user: StationUser, why: str) -> int:
        """Close every connection whose session runs on ``user``'s token (audited)."""
        n = 0
        for conn, u in self.sessions():
            if u is user or (user.token_id is not None and u.token_id == user.token_id):
                transport = conn.transport
                if transport is not None:  # after the answer to the call being served
                    asyncio.get_running_loop().call_later(0.05, transport.close)
                n += 1
                log.warning("OPC UA: closing the session of %r from %s: %s", u.name,
                            conn.peer_name, why)
                with contextlib.suppress(Exception):
                    await asyncio.to_thread(
                        self.station.store.audit, f"{u.station_role}:opcua:{u.name}",
                        "opcua.session.close", u.token_id, None,
                        {"reason": why, "peer": str(conn.peer_name)})
        return n

    async def check_sessions(self) -> None:
        """Close sessions whose API token is revoked, expired or holds another role now."""
        seen: set[int] = set()
        for _, user in self.sessions():
            if user.secret is None or id(user) in seen:
                continue
            seen.add(id(user))
            role = await self.users.current_role(user)
            if role != user.station_role:
                why = ("token revoked or expired" if role is None
                       else f"token role changed {user.station_role!r} -> {role!r}")
                await self.close_sessions_of(user, why)

    async def _keep(self) -> None:
        while True:
            await asyncio.sleep(self.cfg.session_check_s)
            try:
                await self.publisher.refresh_state()
                await self.check_sessions()
            except Exception:  # keep housekeeping alive; the next round retries
                log.exception("OPC UA housekeeping failed")

    # ------------------------------------------------------------------ bus (LineInterfaces)
    async def on_selected(self, recipe_id: str | None) -> None:
        await self.publisher.on_selected(recipe_id)

    async def on_event(self, event: Event, result: dict[str, Any] | None) -> None:
        if self.server is None:
            return
        await self.publisher.on_event(event, result)

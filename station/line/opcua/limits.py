"""Connection limits of the OPC UA endpoint: a bad client cannot use up the connections.

asyncua refuses a connection at ``max_connections`` and closes one that has not activated a
session after ``max_pending_activation_seconds``. With only that, idle TCP connections that
never say Hello fill the table and lock every new client out until they time out. Here a new
connection at the limit closes the *oldest connection without an activated session* instead
(it has had the longest to finish its handshake); only when every connection has an activated
session is the new one refused. Both are logged (``station.line.opcua``).
"""

from __future__ import annotations

import logging
from typing import Any

from asyncua import Server
from asyncua.server.binary_server_asyncio import BinaryServer, OPCUAProtocol

__all__ = ["StationServer"]

log = logging.getLogger("station.line.opcua")


def _activated(protocol: OPCUAProtocol) -> bool:
    session = getattr(protocol.processor, "session", None)
    return session is not None and session.is_activated()


class _Protocol(OPCUAProtocol):
    def connection_made(self, transport: Any) -> None:
        if len(self.clients) >= self.iserver.max_connections:
            idle = next((c for c in self.clients if not _activated(c)), None)
            peer = transport.get_extra_info("peername")
            if idle is None:
                log.warning("OPC UA: refused a connection from %s: %d connections, all with "
                            "a session (opcua.max_connections)", peer, len(self.clients))
                transport.close()
                return
            log.warning("OPC UA: at %d connections; closed %s (no session yet) for a new one "
                        "from %s", len(self.clients), idle.peer_name, peer)
            self.clients.remove(idle)
            if idle.transport is not None:
                idle.transport.close()
        super().connection_made(transport)


class _BinaryServer(BinaryServer):
    def _make_protocol(self) -> OPCUAProtocol:
        return _Protocol(iserver=self.iserver, policies=self._policies, clients=self.clients,
                         closing_tasks=self.closing_tasks, limits=self.limits)


class StationServer(Server):
    """asyncua's server with :class:`_Protocol`'s connection handling."""

    def configure_limits(self, *, max_connections: int, handshake_timeout_s: float) -> None:
        self.iserver.max_connections = max_connections
        self.iserver.max_pending_activation_seconds = handshake_timeout_s

    async def start(self) -> None:
        # Server.start with the BinaryServer above (asyncua 2.1 builds its own there).
        await self._setup_server_nodes()
        await self.iserver.start()
        try:
            host, port = self._get_bind_socket_info()
            self.bserver = _BinaryServer(self.iserver, host or "", port or 0, self.limits)
            self.bserver.set_policies(self._policies)
            await self.bserver.start()
        except Exception:
            await self.iserver.stop()
            raise

    def connections(self) -> list[OPCUAProtocol]:
        return list(self.bserver.clients) if self.bserver is not None else []

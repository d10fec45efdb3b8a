"""A Modbus TCP server that bounds its connections (Modbus itself has no authentication).

:class:`GuardedTcpServer` is pymodbus' ``ModbusTcpServer`` with two limits a bad or
misconfigured client cannot get past:

- at most ``max_connections`` open connections: one more is closed at once, and the
  refusal is logged (warning, with the peer address);
- a connection that sends no request for ``idle_timeout_s`` — from its connect (the
  "handshake": a client that connects and never speaks) or from its last request — is
  closed, logged at info.

A PLC polls every few hundred milliseconds, so a minute of silence means the peer is
gone (or never was a PLC). Modbus has no login, so these limits (and binding the server
to the line network only) are all the protection it has.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any

from pymodbus.server import ModbusTcpServer
from pymodbus.server.requesthandler import ServerRequestHandler

__all__ = ["GuardedTcpServer"]

log = logging.getLogger("station.line.plc")


class _GuardedHandler(ServerRequestHandler):
    """One client connection: refused over the limit, closed when idle."""

    def __init__(self, owner: GuardedTcpServer, *args: Any) -> None:
        super().__init__(owner, *args)
        self._guard = owner
        self._idle: asyncio.TimerHandle | None = None
        self._peer = "?"

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        peer = transport.get_extra_info("peername")
        self._peer = f"{peer[0]}:{peer[1]}" if peer else "?"
        # The listener has already counted this connection (handle_new_connection).
        if self._guard.open_connections() > self._guard.max_connections:
            self._guard.refused += 1
            log.warning("modbus: refused connection from %s: %d connections open (limit "
                        "plc.modbus.max_connections=%d)", self._peer,
                        self._guard.open_connections() - 1, self._guard.max_connections)
            super().connection_made(transport)
            self.close()
            return
        super().connection_made(transport)
        self._arm()

    def _arm(self) -> None:
        if self._idle is not None:
            self._idle.cancel()
        self._idle = asyncio.get_running_loop().call_later(self._guard.idle_timeout_s,
                                                            self._expire)

    def _expire(self) -> None:
        self._guard.idle_closed += 1
        log.info("modbus: closed connection from %s: no request for %.0f s "
                 "(plc.modbus.idle_timeout_s)", self._peer, self._guard.idle_timeout_s)
        self.close()

    def callback_data(self, data: bytes, addr: tuple | None = None) -> int:
        self._arm()
        return super().callback_data(data, addr)

    def callback_disconnected(self, exc: Exception | None) -> None:
        if self._idle is not None:
            self._idle.cancel()
            self._idle = None
        super().callback_disconnected(exc)


class GuardedTcpServer(ModbusTcpServer):
    """``ModbusTcpServer`` with a connection limit and an idle/handshake timeout."""

    def __init__(self, *args: Any, max_connections: int, idle_timeout_s: float,
                 **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.max_connections = max_connections
        self.idle_timeout_s = idle_timeout_s
        self.refused = 0
        self.idle_closed = 0

    def open_connections(self) -> int:
        return len(self.active_connections)

    def callback_new_connection(self) -> _GuardedHandler:
        return _GuardedHandler(self, self.trace_packet, self.trace_pdu, self.trace_connect)

"""TCP byte pipe with named errors, shared by the TCP-attached devices.

Opens the socket with an explicit timeout (``TCP_NODELAY``: these protocols send
short request frames that must leave at once — Nagle would add up to 40 ms each),
reads and writes bytes, and turns the OS's errors into the station's tree. Framing
and request matching live in each device's ``codec`` and ``device``; a device
package subclasses :class:`TcpTransport` only to word its hints for the operator.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
from urllib.parse import urlsplit

from drivers.errors import ConnectionLostError, DeviceTimeoutError, NotConnectedError

__all__ = ["TcpTransport", "tcp_address"]


def tcp_address(url: str, what: str) -> tuple[str, int]:
    """``"tcp://host:port"`` (or ``"host:port"``) -> ``(host, port)``; ``what`` names the
    device in the ``ValueError`` for anything else."""
    parts = urlsplit(url if "://" in url else f"tcp://{url}")
    if parts.scheme != "tcp" or not parts.hostname or parts.port is None:
        raise ValueError(f"{what} url must look like tcp://host:port, got {url!r}")
    return parts.hostname, parts.port


class TcpTransport:
    """One TCP connection to ``host:port``."""

    #: Bytes asked of the socket per read.
    read_chunk = 1 << 16
    #: What the peer is called in messages ("the controller", "the peer").
    peer = "the peer"
    #: Hint when the connection attempt times out.
    hint_timeout = "check the device's power, network cable and IP address"
    #: Hint when the connection is refused or unreachable.
    hint_refused = "power the device (or start the simulator); check host and port"
    #: Hint when an open connection breaks.
    hint_lost = "the device closed or reset the connection; reconnect with connect()"

    def __init__(self, host: str, port: int, *, name: str) -> None:
        self.host = host
        self.port = int(port)
        self.name = name
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None

    @property
    def is_open(self) -> bool:
        return self._writer is not None and not self._writer.is_closing()

    async def open(self, timeout_s: float) -> None:
        """Connect; DeviceTimeoutError or NotConnectedError if the device is not there."""
        try:
            async with asyncio.timeout(timeout_s):
                self._reader, self._writer = await asyncio.open_connection(self.host, self.port)
        except TimeoutError as exc:
            raise DeviceTimeoutError(
                f"no TCP connection to {self.host}:{self.port} within {timeout_s} s",
                device=self.name, hint=self.hint_timeout,
            ) from exc
        except OSError as exc:
            raise NotConnectedError(
                f"cannot connect to {self.host}:{self.port}: {exc.strerror or exc}",
                device=self.name, hint=self.hint_refused,
            ) from exc
        sock = self._writer.get_extra_info("socket")
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def _lost(self, what: str, exc: BaseException | None = None) -> ConnectionLostError:
        detail = f": {exc}" if exc else ""
        return ConnectionLostError(
            f"connection to {self.host}:{self.port} lost while {what}{detail}",
            device=self.name, hint=self.hint_lost,
        )

    def _not_connected(self) -> NotConnectedError:
        return NotConnectedError("not connected", device=self.name, hint="call connect() first")

    async def write(self, data: bytes) -> None:
        if self._writer is None:
            raise self._not_connected()
        try:
            self._writer.write(data)
            await self._writer.drain()
        except (ConnectionError, OSError) as exc:
            raise self._lost("sending", exc) from exc

    async def read(self) -> bytes:
        """Next chunk of bytes; ConnectionLostError at EOF or reset."""
        if self._reader is None:
            raise self._not_connected()
        try:
            data = await self._reader.read(self.read_chunk)
        except (ConnectionError, OSError) as exc:
            raise self._lost("receiving", exc) from exc
        if not data:
            raise self._lost(f"receiving ({self.peer} closed the connection)")
        return data

    async def close(self) -> None:
        writer, self._writer, self._reader = self._writer, None, None
        if writer is None:
            return
        writer.close()
        with contextlib.suppress(ConnectionError, OSError):
            await writer.wait_closed()

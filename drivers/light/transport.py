"""TCP transport of the LED light controller: a line pipe with named errors.

Opens the socket with an explicit timeout, writes request lines, reads bytes;
the OS's errors become the station's tree. Framing lives in ``codec``.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket

from drivers.errors import ConnectionLostError, DeviceTimeoutError, NotConnectedError

__all__ = ["TcpTransport"]


class TcpTransport:
    """One TCP connection to ``host:port``."""

    def __init__(self, host: str, port: int, *, name: str = "light") -> None:
        self.host = host
        self.port = int(port)
        self.name = name
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None

    @property
    def is_open(self) -> bool:
        return self._writer is not None and not self._writer.is_closing()

    async def open(self, timeout_s: float) -> None:
        try:
            async with asyncio.timeout(timeout_s):
                self._reader, self._writer = await asyncio.open_connection(self.host, self.port)
        except TimeoutError as exc:
            raise DeviceTimeoutError(
                f"no TCP connection to {self.host}:{self.port} within {timeout_s} s",
                device=self.name,
                hint="check the controller's power, network cable and IP address",
            ) from exc
        except OSError as exc:
            raise NotConnectedError(
                f"cannot connect to {self.host}:{self.port}: {exc.strerror or exc}",
                device=self.name,
                hint="power the light controller (or start the simulator); check host and port",
            ) from exc
        sock = self._writer.get_extra_info("socket")
        if sock is not None:
            # One short line per source switch: Nagle would add up to 40 ms each.
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def _lost(self, what: str, exc: BaseException | None = None) -> ConnectionLostError:
        detail = f": {exc}" if exc else ""
        return ConnectionLostError(
            f"connection to {self.host}:{self.port} lost while {what}{detail}",
            device=self.name,
            hint="the controller reset or the cable was pulled (it switches all channels off); "
            "reconnect with connect()",
        )

    async def write(self, data: bytes) -> None:
        if self._writer is None:
            raise NotConnectedError("not connected", device=self.name, hint="call connect() first")
        try:
            self._writer.write(data)
            await self._writer.drain()
        except (ConnectionError, OSError) as exc:
            raise self._lost("sending", exc) from exc

    async def read(self) -> bytes:
        if self._reader is None:
            raise NotConnectedError("not connected", device=self.name, hint="call connect() first")
        try:
            data = await self._reader.read(4096)
        except (ConnectionError, OSError) as exc:
            raise self._lost("receiving", exc) from exc
        if not data:
            raise self._lost("receiving (the controller closed the connection)")
        return data

    async def close(self) -> None:
        writer, self._writer, self._reader = self._writer, None, None
        if writer is None:
            return
        writer.close()
        with contextlib.suppress(ConnectionError, OSError):
            await writer.wait_closed()

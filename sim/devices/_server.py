"""The TCP server loop shared by the simulated devices that speak a framed protocol.

A simulated device (the light-field generator's display app, the light controller)
subclasses :class:`FramedServer` and says what its protocol does: ``_decoder()``
makes the driver's own stream decoder (a :class:`drivers.link.FrameCodec`),
``_serve(frame, writer)`` executes one request and answers it, ``_bad_frame(exc)``
is the reply to bytes that are no request. The server listens on 127.0.0.1 on a
free port, serves each connection in its own task, passes replies through the
device's fault injection (``faults._mangle``; ``faults.stalled`` swallows the
bad-frame reply too), and drops every connection on ``close``.
"""

from __future__ import annotations

import abc
import asyncio
import contextlib
import socket
import struct
from typing import Any, Self

from drivers.errors import ProtocolError
from drivers.link import FrameCodec, feed_all

__all__ = ["FramedServer"]


class FramedServer(abc.ABC):
    """Base of a simulated TCP device; see the module docstring."""

    #: Bytes asked of the socket per read.
    read_chunk = 1 << 16
    #: The device's fault injection: ``stalled`` and ``_mangle(reply) -> bytes``.
    faults: Any

    def __init__(self) -> None:
        self.connections = 0
        self._server: asyncio.Server | None = None
        self._handlers: set[asyncio.Task] = set()
        self._writers: set[asyncio.StreamWriter] = set()
        self.host = "127.0.0.1"
        self.port = 0

    # -- what a device says --------------------------------------------------

    @abc.abstractmethod
    def _decoder(self) -> FrameCodec[Any]:
        """A fresh stream decoder of the device's requests."""

    @abc.abstractmethod
    async def _serve(self, frame: Any, writer: asyncio.StreamWriter) -> bool:
        """Execute one request and answer it; False when the connection is to end."""

    @abc.abstractmethod
    def _bad_frame(self, exc: ProtocolError) -> bytes:
        """The reply to bytes that are no request."""

    def _disconnected(self) -> None:  # noqa: B027 (an optional hook)
        """A connection ended (the device may make itself safe)."""

    # -- the server ------------------------------------------------------------

    @property
    def url(self) -> str:
        return f"tcp://{self.host}:{self.port}"

    async def start(self) -> str:
        """Listen on 127.0.0.1, a free port; returns ``tcp://127.0.0.1:PORT``."""
        if self._server is not None:
            return self.url
        self._server = await asyncio.start_server(self._handle, self.host, 0)
        self.port = self._server.sockets[0].getsockname()[1]
        return self.url

    async def close(self) -> None:
        """Stop listening, drop every connection, end every handler task."""
        server, self._server = self._server, None
        if server is not None:
            server.close()
        for writer in list(self._writers):
            writer.transport.abort()
        # Aborted sockets end the handlers' reads; cancel only what still lingers.
        handlers = list(self._handlers)
        if handlers:
            _, lingering = await asyncio.wait(handlers, timeout=1.0)
            for task in lingering:
                task.cancel()
            await asyncio.gather(*lingering, return_exceptions=True)
        if server is not None:
            await server.wait_closed()

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self._handlers.add(task)
        self._writers.add(writer)
        self.connections += 1
        decoder = self._decoder()
        try:
            while data := await reader.read(self.read_chunk):
                for item in feed_all(decoder, data):
                    if isinstance(item, ProtocolError):
                        if not self.faults.stalled:
                            await self._send(writer, self._bad_frame(item))
                    elif not await self._serve(item, writer):
                        return
        except (ConnectionError, OSError):
            return
        except asyncio.CancelledError:
            # asyncio.streams (3.11) reports a cancelled handler task as an error;
            # ending normally is the clean way out for a server-side handler.
            return
        finally:
            self._handlers.discard(task)
            self._writers.discard(writer)
            writer.transport.abort()
            self._disconnected()

    async def _send(self, writer: asyncio.StreamWriter, data: bytes) -> None:
        writer.write(self.faults._mangle(data))
        await writer.drain()

    def _reset(self, writer: asyncio.StreamWriter) -> None:
        sock = writer.get_extra_info("socket")
        if sock is not None:
            # Linger 0 makes close() send RST, which the client sees as ECONNRESET.
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        writer.transport.abort()

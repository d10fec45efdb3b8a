"""One codec shape and one request/reply engine for the framed device protocols.

The scanner (binary frames over USB or serial), the light-field generator (binary
frames over TCP) and the light controller (ASCII lines over TCP) differ in their
bytes, not in how requests meet replies. After pymodbus (``framer/base.py``: one
decoder signature for every framer; ``transaction/transaction.py``: one request
path with no-op trace hooks) they share:

* :class:`FrameCodec` — a sans-IO stream decoder: ``feed(data) -> list[frame]``
  returns every frame completed by ``data``, in order. Bytes that cannot be a
  frame raise :class:`~drivers.errors.ProtocolError` whose ``frames`` holds the
  good frames decoded before them in that call; the bytes after stay buffered,
  so ``feed(b"")`` carries on. :func:`collect` turns a ``next frame or None``
  step into that shape; :func:`feed_all` feeds and carries on past bad bytes,
  yielding frames and errors in stream order (the reader here, the simulated
  devices' servers).
* :class:`RequestLink` — one reader task decodes the link and hands each frame to
  the future waiting for its key (a request id, a sequence number, a reply kind);
  a frame nobody waits for is counted in ``unmatched`` and dropped, so a late
  reply after a timeout is never taken for the answer to the next request.
  Every request has an explicit timeout; a corrupted stream fails the requests
  then in flight with ``ProtocolError`` and the decoder resynchronises; a lost
  link fails them with :class:`~drivers.errors.ConnectionLostError` and later
  requests fail fast until the device reconnects. Errors name the device and
  say what to do.
* :class:`LinkTrace` — hooks called on every send, chunk, frame, unmatched frame,
  timeout and failure; they do nothing unless a subclass records them.

A device keeps its protocol knowledge (what a reply means, ERROR codes, the
operator's hints) and passes it in: ``key`` maps a frame to the request it
answers (``None``: nobody's), ``notice`` sees every frame first and may take it
(an unsolicited notice, a streamed scan line).
"""

from __future__ import annotations

import asyncio
import copy
import logging
from collections.abc import Callable, Hashable, Iterator
from typing import Generic, Protocol, TypeVar

from drivers.errors import (
    ConnectionLostError,
    DeviceTimeoutError,
    NotConnectedError,
    ProtocolError,
    StationError,
)

__all__ = ["FrameCodec", "LinkTrace", "Pipe", "RequestLink", "collect", "feed_all"]

log = logging.getLogger(__name__)

F = TypeVar("F")


class FrameCodec(Protocol[F]):
    """A stream decoder of one protocol (see the module docstring for the contract)."""

    def feed(self, data: bytes) -> list[F]: ...


def collect(next_frame: Callable[[], F | None]) -> list[F]:
    """Call ``next_frame`` until it returns ``None``: the frames, in order.

    A ``ProtocolError`` it raises leaves with the frames before it in ``frames``.
    """
    out: list[F] = []
    try:
        while (frame := next_frame()) is not None:
            out.append(frame)
    except ProtocolError as exc:
        exc.frames = list(out)
        raise
    return out


def feed_all(decoder: FrameCodec[F], data: bytes) -> Iterator[F | ProtocolError]:
    """Feed ``data``; yield its frames and, where bytes were bad, the ``ProtocolError``,
    in stream order, carrying on after each error until the decoder needs more bytes.

    Ends: each error drops at least one byte from the decoder's buffer.
    """
    while True:
        try:
            frames = decoder.feed(data)
        except ProtocolError as exc:
            yield from exc.frames
            yield exc
            data = b""  # the rest stays buffered
            continue
        yield from frames
        return


class Pipe(Protocol):
    """The byte link under a :class:`RequestLink` (``drivers.tcp.TcpTransport``...)."""

    @property
    def is_open(self) -> bool: ...

    async def write(self, data: bytes) -> None: ...

    async def read(self) -> bytes: ...

    async def close(self) -> None: ...


class LinkTrace:
    """No-op hooks of a :class:`RequestLink`; override the ones to record.

    They run on the event loop inside the link, so keep them quick and never raise.
    """

    def sent(self, device: str, key: Hashable, data: bytes) -> None:
        """A request of ``key`` went out."""

    def received(self, device: str, data: bytes) -> None:
        """A chunk of bytes came in."""

    def frame(self, device: str, frame: object) -> None:
        """A frame was decoded (before it is matched)."""

    def unmatched(self, device: str, frame: object) -> None:
        """A frame nobody waited for was dropped."""

    def timeout(self, device: str, key: Hashable, what: str) -> None:
        """The request of ``key`` got no reply in time."""

    def failed(self, device: str, exc: StationError) -> None:
        """The requests in flight failed with ``exc`` (corrupt stream or lost link)."""


_NO_TRACE = LinkTrace()


def _copy(exc: StationError) -> StationError:
    """A fresh exception of the same kind and fields (each waiter gets its own traceback)."""
    return copy.copy(exc)


class RequestLink(Generic[F]):
    """Requests and replies of one device over one :class:`Pipe`.

    Parameters
    ----------
    name : str
        The device's name in errors and logs.
    key : callable
        ``key(frame)``: the key of the request the frame answers, or ``None``.
    notice : callable, optional
        ``notice(frame) -> bool`` sees every frame first; True means it took it.
    on_failure : callable, optional
        ``on_failure(exc)`` whenever the requests in flight fail (a corrupt stream, a
        lost link, :meth:`fail_pending`): for a device that also waits on frames
        its ``notice`` takes (a scan's line stream).
    trace : LinkTrace, optional
        Hooks (none by default).
    """

    def __init__(
        self,
        name: str,
        *,
        key: Callable[[F], Hashable | None],
        notice: Callable[[F], bool] | None = None,
        on_failure: Callable[[StationError], None] | None = None,
        trace: LinkTrace | None = None,
    ) -> None:
        self.name = name
        self._key = key
        self._notice = notice
        self._on_failure = on_failure
        self.trace = trace or _NO_TRACE
        self._pipe: Pipe | None = None
        self._reader: asyncio.Task[None] | None = None
        self._pending: dict[Hashable, asyncio.Future[F]] = {}
        self.failure: StationError | None = None
        #: Frames that answered no waiting request (late, duplicated, unknown).
        self.unmatched = 0

    # -- state ---------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self._pipe is not None and self._pipe.is_open and self.failure is None

    def check(self) -> None:
        """Raise the link's failure, or ``NotConnectedError`` while it is not open."""
        if self.failure is not None:
            raise _copy(self.failure)
        if self._pipe is None or not self._pipe.is_open:
            raise NotConnectedError("not connected", device=self.name, hint="call connect() first")

    # -- lifecycle -----------------------------------------------------------

    def start(self, pipe: Pipe, decoder: FrameCodec[F]) -> None:
        """Serve an opened ``pipe``, decoded by a fresh ``decoder``; clears an old failure."""
        if self._reader is not None:
            raise RuntimeError(f"{self.name}: link already started; close() it first")
        self.failure = None
        self._pipe = pipe
        self._reader = asyncio.create_task(self._read_loop(pipe, decoder),
                                           name=f"{self.name}-reader")

    async def close(self) -> None:
        """Stop the reader, close the pipe, fail waiting requests. Idempotent."""
        reader, self._reader = self._reader, None
        if reader is not None and reader is not asyncio.current_task():
            reader.cancel()
            # wait() neither raises the task's error nor swallows our own cancellation.
            await asyncio.wait([reader])
        pipe, self._pipe = self._pipe, None
        if pipe is not None:
            await pipe.close()
        self.fail_pending(
            NotConnectedError("connection closed", device=self.name, hint="call connect() again")
        )

    def fail(self, exc: StationError) -> None:
        """Declare the link dead: the requests in flight and every later one raise ``exc``."""
        if self.failure is None:
            self.failure = exc
            log.warning("%s", exc)
        self.fail_pending(exc)

    async def abort(self, exc: StationError) -> None:
        """:meth:`fail`, then close the pipe (the peer is gone or stalled)."""
        self.fail(exc)
        if self._pipe is not None:
            await self._pipe.close()

    def fail_pending(self, exc: StationError) -> None:
        """Fail every request in flight with (a copy of) ``exc``."""
        if self._pending:
            self.trace.failed(self.name, exc)
        if self._on_failure is not None:
            self._on_failure(exc)
        for fut in list(self._pending.values()):
            if not fut.done():
                fut.set_exception(_copy(exc))
        # Futures stay registered until their waiter pops them.

    # -- requests ------------------------------------------------------------

    async def send(self, data: bytes) -> None:
        """Send ``data`` and wait for nothing (a reply is dropped as unmatched)."""
        self.check()
        assert self._pipe is not None
        await self._pipe.write(data)
        self.trace.sent(self.name, None, data)

    async def request(
        self, data: bytes, key: Hashable, *, what: str, timeout_s: float, hint: str,
        late: str | None = None,
    ) -> F:
        """Send ``data`` and return the frame of ``key`` that answers it.

        Raises
        ------
        DeviceTimeoutError
            ``late`` (default ``"no reply to {what} within {timeout_s} s"``) with ``hint``.
        ConnectionLostError, NotConnectedError, ProtocolError
            The link failed, was never opened, or the stream was corrupted meanwhile.
        """
        self.check()
        pipe = self._pipe
        assert pipe is not None
        fut: asyncio.Future[F] = asyncio.get_running_loop().create_future()
        self._pending[key] = fut
        try:
            async with asyncio.timeout(timeout_s):
                await pipe.write(data)
                self.trace.sent(self.name, key, data)
                return await fut
        except TimeoutError as exc:
            self.trace.timeout(self.name, key, what)
            raise DeviceTimeoutError(
                late or f"no reply to {what} within {timeout_s} s", device=self.name, hint=hint
            ) from exc
        finally:
            if self._pending.get(key) is fut:
                del self._pending[key]

    # -- reader --------------------------------------------------------------

    def _dispatch(self, frame: F) -> None:
        self.trace.frame(self.name, frame)
        if self._notice is not None and self._notice(frame):
            return
        key = self._key(frame)
        fut = None if key is None else self._pending.get(key)
        if fut is None or fut.done():
            self.unmatched += 1
            self.trace.unmatched(self.name, frame)
            log.debug("%s: dropped a reply nobody waits for (%r)", self.name, key)
            return
        fut.set_result(frame)

    async def _read_loop(self, pipe: Pipe, decoder: FrameCodec[F]) -> None:
        try:
            while True:
                data = await pipe.read()
                self.trace.received(self.name, data)
                for item in feed_all(decoder, data):
                    if isinstance(item, ProtocolError):
                        log.warning("%s", item)
                        self.fail_pending(item)
                    else:
                        self._dispatch(item)
        except StationError as exc:  # the pipe's ConnectionLostError, NotConnectedError
            self.fail(exc)
        except Exception as exc:  # a reader that dies silently would turn every call into a timeout
            log.exception("%s: reader failed", self.name)
            self.fail(
                ConnectionLostError(
                    f"reply reader failed: {exc!r}",
                    device=self.name,
                    hint="this is a driver bug; reconnect and report it",
                )
            )

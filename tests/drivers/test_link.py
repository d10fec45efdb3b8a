"""drivers.link: the codec shape helpers and the request/reply engine on an in-memory pipe."""

from __future__ import annotations

import asyncio

import pytest

from drivers import errors
from drivers.link import LinkTrace, RequestLink, collect, feed_all


class Lines:
    """A toy FrameCodec: ``key=value\\n`` lines; a line without ``=`` is a ProtocolError."""

    def __init__(self) -> None:
        self.buf = b""

    def feed(self, data: bytes) -> list[tuple[str, str]]:
        self.buf += data
        return collect(self._next)

    def _next(self) -> tuple[str, str] | None:
        line, nl, rest = self.buf.partition(b"\n")
        if not nl:
            return None
        self.buf = rest
        key, eq, value = line.decode().partition("=")
        if not eq:
            raise errors.ProtocolError(f"bad line {line!r}", device="toy")
        return key, value


class MemoryPipe:
    """The peer's side is ``replies`` (bytes to deliver) and ``sent``."""

    def __init__(self) -> None:
        self.replies: asyncio.Queue[bytes] = asyncio.Queue()
        self.sent: list[bytes] = []
        self.is_open = True

    async def write(self, data: bytes) -> None:
        self.sent.append(data)

    async def read(self) -> bytes:
        data = await self.replies.get()
        if not data:
            raise errors.ConnectionLostError("peer closed", device="toy", hint="reconnect")
        return data

    async def close(self) -> None:
        self.is_open = False


class Recorder(LinkTrace):
    def __init__(self) -> None:
        self.events: list[tuple[str, object]] = []

    def sent(self, device, key, data):
        self.events.append(("sent", key))

    def frame(self, device, frame):
        self.events.append(("frame", frame))

    def unmatched(self, device, frame):
        self.events.append(("unmatched", frame))

    def timeout(self, device, key, what):
        self.events.append(("timeout", key))

    def failed(self, device, exc):
        self.events.append(("failed", type(exc).__name__))


def test_collect_and_feed_all_keep_stream_order():
    d = Lines()
    with pytest.raises(errors.ProtocolError, match="bad line") as info:
        d.feed(b"a=1\nnonsense\nb=2\n")
    assert info.value.frames == [("a", "1")]
    assert d.feed(b"") == [("b", "2")]
    items = list(feed_all(Lines(), b"a=1\nx\nb=2\ny\nc="))
    kinds = [type(i).__name__ if isinstance(i, Exception) else i for i in items]
    assert kinds == [("a", "1"), "ProtocolError", ("b", "2"), "ProtocolError"]


async def test_requests_meet_their_replies_by_key_and_strays_are_counted():
    trace = Recorder()
    link: RequestLink[tuple[str, str]] = RequestLink(
        "toy", key=lambda f: f[0], notice=lambda f: f[0] == "note", trace=trace
    )
    pipe = MemoryPipe()
    link.start(pipe, Lines())
    first = asyncio.create_task(link.request(b"a?", "a", what="A", timeout_s=2.0, hint="h"))
    second = asyncio.create_task(link.request(b"b?", "b", what="B", timeout_s=2.0, hint="h"))
    await asyncio.sleep(0)
    pipe.replies.put_nowait(b"z=stray\nnote=x\nb=2\na=1\n")  # out of order, one stray, one notice
    assert await first == ("a", "1") and await second == ("b", "2")
    assert link.unmatched == 1 and pipe.sent == [b"a?", b"b?"]
    assert ("unmatched", ("z", "stray")) in trace.events
    assert ("sent", "a") in trace.events and ("frame", ("note", "x")) in trace.events
    await link.close()
    assert not link.connected


async def test_timeout_corruption_and_loss_are_named_errors():
    trace = Recorder()
    link: RequestLink[tuple[str, str]] = RequestLink("toy", key=lambda f: f[0], trace=trace)
    pipe = MemoryPipe()
    with pytest.raises(errors.NotConnectedError, match="toy: not connected — call connect"):
        await link.request(b"a?", "a", what="A", timeout_s=1.0, hint="h")
    link.start(pipe, Lines())
    with pytest.raises(errors.DeviceTimeoutError, match=r"toy: no reply to A within 0\.05 s — h"):
        await link.request(b"a?", "a", what="A", timeout_s=0.05, hint="h")
    assert ("timeout", "a") in trace.events
    pending = asyncio.create_task(link.request(b"b?", "b", what="B", timeout_s=2.0, hint="h"))
    await asyncio.sleep(0)
    pipe.replies.put_nowait(b"garbage\n")
    with pytest.raises(errors.ProtocolError, match="bad line"):
        await pending
    assert link.connected  # the decoder resynchronised
    pending = asyncio.create_task(link.request(b"c?", "c", what="C", timeout_s=2.0, hint="h"))
    await asyncio.sleep(0)
    pipe.replies.put_nowait(b"")  # the peer goes away
    with pytest.raises(errors.ConnectionLostError, match="peer closed"):
        await pending
    assert not link.connected
    with pytest.raises(errors.ConnectionLostError):  # fails fast until restarted
        await link.request(b"d?", "d", what="D", timeout_s=2.0, hint="h")
    await link.close()

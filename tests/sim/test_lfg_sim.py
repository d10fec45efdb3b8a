"""The simulated LFG app over a raw socket: server-side validation and fault replies."""

from __future__ import annotations

import asyncio
import contextlib

import numpy as np
import pytest

from drivers.errors import ProtocolError
from drivers.lfg import codec
from drivers.lfg.codec import Ack, Err, ErrorCode, FrameDecoder, MsgType
from sim.devices.lfg import LEVELS, LfgSimulator


class Raw:
    """A bare protocol peer: write frames, read decoded replies."""

    def __init__(self, reader, writer):
        self.reader, self.writer = reader, writer
        self.decoder = FrameDecoder()
        self.frames: list = []

    async def send(self, data: bytes) -> None:
        self.writer.write(data)
        await self.writer.drain()

    async def reply(self, timeout_s: float = 2.0):
        async with asyncio.timeout(timeout_s):
            while not self.frames:
                data = await self.reader.read(65536)
                if not data:
                    raise ConnectionError("closed")
                self.frames += self.decoder.feed(data)
            frame = self.frames.pop(0)
            return frame, codec.decode_message(frame)

    async def close(self) -> None:
        self.writer.close()
        with contextlib.suppress(ConnectionError, OSError):  # the peer may have reset it
            await self.writer.wait_closed()


@pytest.fixture
async def sim():
    async with LfgSimulator(display=(8, 16), seed=3) as s:
        yield s


@pytest.fixture
async def raw(sim):
    r = Raw(*await asyncio.open_connection("127.0.0.1", sim.port))
    yield r
    await r.close()


async def test_start_binds_a_free_loopback_port(sim):
    assert sim.url == f"tcp://127.0.0.1:{sim.port}" and sim.port > 0
    assert await sim.start() == sim.url  # idempotent


def test_constructor_validates():
    with pytest.raises(ValueError, match="display"):
        LfgSimulator(display=(0, 10))
    with pytest.raises(ValueError, match="lens_pitch_px"):
        LfgSimulator(lens_pitch_px=0)


@pytest.mark.parametrize(
    ("msg", "code"),
    [
        (codec.SetPattern("gray", "u", 4), ErrorCode.OUT_OF_RANGE),  # 16 px -> 4 code bits
        (codec.SetPixels(np.ones((3, 3), dtype=bool)), ErrorCode.OUT_OF_RANGE),
        (codec.SetImage(np.zeros((16, 8), dtype=np.uint8)), ErrorCode.OUT_OF_RANGE),
        (codec.Ack(1, 0), ErrorCode.UNKNOWN_TYPE),
    ],
)
async def test_invalid_requests_get_err_and_leave_the_display(sim, raw, msg, code):
    await raw.send(codec.encode_message(msg, 11))
    frame, reply = await raw.reply()
    assert frame.request_id == 11 and isinstance(reply, Err) and reply.code == code
    assert reply.meaning == codec.ERROR_CODES[code][0]
    assert sim.display_seq == 0 and not sim.display.any()


async def test_bad_payload_and_bad_frame(sim, raw):
    await raw.send(codec.encode_frame(MsgType.FILL, 12, b""))
    frame, reply = await raw.reply()
    assert (frame.request_id, reply.code) == (12, ErrorCode.BAD_PAYLOAD)
    good = codec.encode_message(codec.Fill(255), 13)
    await raw.send(b"\xffjunk" + good)
    frame, reply = await raw.reply()
    assert (frame.request_id, reply.code) == (0, ErrorCode.BAD_FRAME)
    assert "dropped 5 byte" in reply.message
    frame, reply = await raw.reply()
    assert frame.request_id == 13 and isinstance(reply, Ack) and reply.display_seq == 1
    assert np.all(sim.display == 1.0)


async def test_pattern_values_and_ack_fields(sim, raw):
    await raw.send(codec.encode_message(codec.SetPattern("binary", "v", 0, False, 100), 1))
    _, reply = await raw.reply()
    assert reply == Ack(int(MsgType.SET_PATTERN), 1)
    assert np.array_equal(sim.display[:4], np.zeros((4, 16), np.float32))
    assert np.all(sim.display[4:] == LEVELS[100])
    assert sim.requests["SET_PATTERN"] == 1


async def test_corruption_is_seeded(sim):
    """Two simulators with one seed corrupt the same bytes."""
    outs = []
    for _ in range(2):
        async with LfgSimulator(display=(8, 16), seed=5) as s:
            r = Raw(*await asyncio.open_connection("127.0.0.1", s.port))
            s.faults.corrupt_next(nbytes=3)
            await r.send(codec.encode_message(codec.Fill(1), 1))
            async with asyncio.timeout(2):
                outs.append(await r.reader.read(65536))
            await r.close()
    assert outs[0] == outs[1] and outs[0] != codec.encode_message(Ack(5, 1), 1)
    with pytest.raises(ProtocolError):
        FrameDecoder().feed(outs[0])


async def test_reset_and_close_end_connections(sim, raw):
    sim.faults.reset_next()
    await raw.send(codec.encode_message(codec.Clear(), 1))
    with pytest.raises((ConnectionError, OSError)):
        await raw.reply()
    other = Raw(*await asyncio.open_connection("127.0.0.1", sim.port))
    await other.send(codec.encode_message(codec.Heartbeat(), 2))
    assert isinstance((await other.reply())[1], Ack)
    await sim.close()  # drops the open connection without leaking its handler
    with pytest.raises((ConnectionError, OSError)):
        await other.reply()
    await other.close()


async def test_faults_clear_disarms_everything(sim, raw):
    sim.faults.reset_next()
    sim.faults.stall()
    sim.faults.corrupt_next()
    sim.faults.error_next()
    sim.faults.garbage_next()
    sim.faults.drop_next()
    sim.faults.duplicate_next()
    sim.faults.clear()
    await raw.send(codec.encode_message(codec.Fill(2), 1))
    assert isinstance((await raw.reply())[1], Ack)

"""Scanner codec: literal frames, faulty frames, resynchronisation, fuzzing."""

from __future__ import annotations

import asyncio
import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.errors import ProtocolError, StationError
from drivers.link import feed_all
from drivers.scanner import ScanConfig, ScannerDevice, codec

START_SEQ1 = bytes.fromhex("a55c 0103 0100 0000 00000000 e11dc1f3 00000000")
ACK_START_SEQ7 = bytes.fromhex("a55c 0182 0700 0000 03000000 84af3556 030100 0a561ce4")
LINE1_SEQ5 = bytes.fromhex(
    "a55c 0183 0500 0000 0a000000 30f3637e 01000000 0100 0200 cdab 05cb4d52"
)


def test_literal_frames_encode():
    assert codec.encode(codec.Start(), 1) == START_SEQ1
    assert codec.encode(codec.Ack(codec.MsgType.START, 1), 7) == ACK_START_SEQ7
    assert codec.encode_line(1, np.array([1, 2, 0xABCD], dtype=np.uint16), 5) == LINE1_SEQ5


def test_literal_header_layout_matches_protocol_md():
    head = struct.pack("<2sBBHHI", b"\xa5\x5c", 1, 0x03, 1, 0, 0)
    assert START_SEQ1[:12] == head
    assert START_SEQ1[12:16] == struct.pack("<I", zlib.crc32(head))
    assert START_SEQ1[16:] == struct.pack("<I", zlib.crc32(b""))


def test_literal_frames_decode():
    dec = codec.FrameDecoder()
    frames = dec.feed(START_SEQ1 + ACK_START_SEQ7 + LINE1_SEQ5)
    assert [f.seq for f in frames] == [1, 7, 5]
    assert frames[0].message == codec.Start()
    assert frames[1].message == codec.Ack(0x03, 1)
    line = frames[2].message
    assert isinstance(line, codec.Line) and line.index == 1
    assert line.values().tolist() == [1, 2, 0xABCD]
    assert dec.buffered == 0 and dec.skipped_bytes == 0


@pytest.mark.parametrize(
    "msg",
    [
        codec.GetInfo(),
        codec.Stop(),
        codec.Info(3, 3, 12, 1397, 1000, 2.5, "LDS-0042"),
        codec.Configure(1000, 1397, 12.5, True),
        codec.Done(1000),
        codec.Error(codec.ErrorCode.LASER_FAULT, "interlock open"),
    ],
)
def test_round_trip(msg):
    (frame,) = codec.FrameDecoder().feed(codec.encode(msg, 65535))
    assert frame.message == msg and frame.seq == 65535


def test_byte_at_a_time_and_split_sync():
    data = START_SEQ1 + LINE1_SEQ5
    dec = codec.FrameDecoder()
    got = []
    for b in data:
        got += dec.feed(bytes([b]))
    assert [type(f.message) for f in got] == [codec.Start, codec.Line]


def test_garbage_is_skipped_and_counted():
    garbage = b"\x00\xff\xa5\x5c\x01\x83junk\xa5"
    dec = codec.FrameDecoder()
    frames = dec.feed(garbage + LINE1_SEQ5 + b"\x13\x37" + START_SEQ1)
    assert [type(f.message) for f in frames] == [codec.Line, codec.Start]
    assert dec.skipped_bytes == len(garbage) + 2


def test_bad_payload_crc_raises_then_decoding_continues():
    bad = bytearray(LINE1_SEQ5)
    bad[22] ^= 0x01  # inside the detector values
    dec = codec.FrameDecoder()
    with pytest.raises(ProtocolError, match="CRC mismatch in LINE frame seq 5") as info:
        dec.feed(START_SEQ1 + bytes(bad) + ACK_START_SEQ7)
    assert info.value.device == "scanner" and info.value.hint
    assert [type(f.message) for f in info.value.frames] == [codec.Start]
    assert [type(f.message) for f in dec.feed(b"")] == [codec.Ack]
    assert dec.frames_rejected == 1


def test_bad_header_crc_is_resynchronised_not_raised():
    bad = bytearray(START_SEQ1)
    bad[4] ^= 0xFF  # seq byte: header CRC fails, so it is not a frame start
    dec = codec.FrameDecoder()
    assert [type(f.message) for f in dec.feed(bytes(bad) + ACK_START_SEQ7)] == [codec.Ack]
    assert dec.skipped_bytes == len(bad)


def _raw_frame(msg_type: int, payload: bytes, *, version: int = 1, length: int | None = None):
    n = len(payload) if length is None else length
    head = struct.pack("<2sBBHHI", codec.SYNC, version, msg_type, 3, 0, n)
    return head + struct.pack("<I", zlib.crc32(head)) + payload + struct.pack(
        "<I", zlib.crc32(payload)
    )


@pytest.mark.parametrize(
    ("frame", "match"),
    [
        (_raw_frame(0x03, b"", version=3), "version 3"),
        (_raw_frame(0x83, b"\x01\x00\x00\x00", version=2), "no index and PSD count"),
        (_raw_frame(0x83, b"\x01\x00\x00\x00\x02\x00\x00\x00" + bytes(12), version=2),
         "PSD field of 2 points does not fit"),
        (_raw_frame(0x02, struct.pack("<IIfB", 4, 4, 10.0, 2)), "flags 0x02 undefined in "
         "protocol version 1"),
        (_raw_frame(0x02, struct.pack("<IIfB", 4, 4, 10.0, 8), version=2), "flags 0x08"),
        (_raw_frame(0x83, b"", length=codec.DEFAULT_MAX_PAYLOAD + 1), "exceeds the limit"),
        (_raw_frame(0x83, b"\x01\x00\x00\x00\x01"), "not an index plus uint16"),
        (_raw_frame(0x82, b"\x03\x01"), "ACK payload is 2 bytes, expected 3"),
        (_raw_frame(0x03, b"\x00"), "START payload is 1 bytes, expected 0"),
        (_raw_frame(0x85, b"\x10\x00\x05ab"), "ERROR message length 5"),
        (_raw_frame(0x85, b"\x10\x00\x02\xff\xfe"), "not valid UTF-8"),
        (_raw_frame(0x42, b""), "unknown frame type 0x42"),
    ],
)
def test_malformed_frames(frame, match):
    dec = codec.FrameDecoder()
    with pytest.raises(ProtocolError, match=match):
        dec.feed(frame + START_SEQ1)
    assert [type(f.message) for f in dec.feed(b"")] == [codec.Start]


def test_buffer_is_bounded_while_waiting_for_a_frame():
    dec = codec.FrameDecoder(max_payload=1024)
    head = struct.pack("<2sBBHHI", codec.SYNC, 1, 0x83, 1, 0, 1000)
    dec.feed(head + struct.pack("<I", zlib.crc32(head)))
    for _ in range(10):
        dec.feed(b"\x00" * 100)
    # 1000 payload bytes were consumed as the frame body; its CRC is garbage.
    with pytest.raises(ProtocolError, match="CRC"):
        dec.feed(b"\x00" * 100)
    assert dec.buffered <= 100
    dec.feed(b"\x01" * 100_000)  # no sync word: nothing is kept
    assert dec.buffered == 0


def test_encode_validates():
    with pytest.raises(ValueError, match="sequence number"):
        codec.encode(codec.Start(), 70000)
    with pytest.raises(ValueError, match="255"):
        codec.encode(codec.Error(1, "x" * 300), 1)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=200), max_size=20))
def test_fuzz_arbitrary_bytes_never_hang_or_raise_foreign_errors(chunks):
    dec = codec.FrameDecoder(max_payload=4096)
    for chunk in chunks:
        try:
            dec.feed(chunk)
        except ProtocolError as exc:
            assert isinstance(exc, StationError) and exc.device == "scanner"
    assert dec.buffered <= 4096 + codec.HEADER_SIZE + codec.TRAILER_SIZE + 200


@settings(max_examples=200, deadline=None)
@given(
    st.binary(max_size=64),
    st.integers(min_value=0, max_value=len(LINE1_SEQ5) - 1),
    st.integers(min_value=1, max_value=255),
)
def test_fuzz_one_flipped_byte_never_yields_a_wrong_line(prefix, pos, flip):
    bad = bytearray(LINE1_SEQ5)
    bad[pos] ^= flip
    items = feed_all(codec.FrameDecoder(), prefix + bytes(bad) + START_SEQ1)
    frames = [f for f in items if not isinstance(f, ProtocolError)]
    lines = [f.message for f in frames if isinstance(f.message, codec.Line)]
    assert lines == []  # a damaged LINE never decodes (CRC), whatever byte was hit
    assert codec.Start() in [f.message for f in frames]


class _ScriptedTransport:
    """A link that delivers scripted chunks, then silence; records what the host wrote."""

    description = "scripted link"

    def __init__(self, chunks):
        self.chunks = list(chunks)
        self.written = b""
        self.is_open = False

    async def open(self, timeout_s):
        self.is_open = True

    async def read(self, timeout_s):
        await asyncio.sleep(0)
        return self.chunks.pop(0) if self.chunks else b""

    async def write(self, data, timeout_s):
        self.written += data

    async def close(self):
        self.is_open = False


@settings(max_examples=60, deadline=None)
@given(st.lists(st.binary(max_size=120), max_size=8), st.sampled_from([0, 1, 2]))
def test_fuzz_device_sees_only_its_own_errors(chunks, prefix_frames):
    """Arbitrary bytes from the scanner, after 0-2 good replies: only driver errors come out."""
    good = [
        codec.encode(codec.Ack(codec.MsgType.STOP, 1), 1),
        codec.encode(codec.Info(3, 3, 12, 100, 100, 2.0, "X"), 2),
    ][:prefix_frames]
    dev = ScannerDevice(_ScriptedTransport(good + chunks), line_timeout_s=0.01)

    async def session():
        await dev.connect(timeout_s=0.02)
        await dev.configure(ScanConfig(2, 2), timeout_s=0.02)
        await dev.scan(timeout_s=0.05)

    try:
        asyncio.run(session())
    except StationError as exc:
        assert exc.device == "scanner" and exc.hint

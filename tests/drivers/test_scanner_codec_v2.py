"""Scanner protocol version 2: PSD means in LINE frames, counts off, version negotiation."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from drivers.errors import ProtocolError
from drivers.link import feed_all
from drivers.scanner import codec

# LINE 1, seq 5, version 2: counts [1, 2], PSD means [(0.5, -1.0)].
LINE1_V2_SEQ5 = bytes.fromhex(
    "a55c 0283 0500 0000 14000000 9f689225"
    " 01000000 01000000 0100 0200 0000003f 000080bf 09b4a618"
)


def test_literal_v2_line_matches_protocol_md():
    frame = codec.encode_line(1, np.array([1, 2], np.uint16), 5,
                              psd=np.array([[0.5, -1.0]], np.float32))
    head = struct.pack("<2sBBHHI", codec.SYNC, 2, 0x83, 5, 0, 20)
    payload = struct.pack("<IIHHff", 1, 1, 1, 2, 0.5, -1.0)
    assert frame == head + struct.pack("<I", zlib.crc32(head)) + payload + struct.pack(
        "<I", zlib.crc32(payload))
    assert frame == LINE1_V2_SEQ5
    (f,) = codec.FrameDecoder().feed(frame)
    line = f.message
    assert f.version == 2 and line.version == 2 and line.index == 1
    assert line.values().tolist() == [1, 2]
    assert line.psd_values().tolist() == [[0.5, -1.0]]


def test_v1_frames_are_unchanged_and_still_decoded():
    v1 = codec.encode_line(1, np.array([1, 2, 0xABCD], np.uint16), 5)
    assert v1[2] == 1
    (f,) = codec.FrameDecoder().feed(v1)
    assert f.version == 1 and f.message.psd == b"" and f.message.values().tolist() == [
        1, 2, 0xABCD]


def test_counts_off_line_carries_only_means():
    frame = codec.encode_line(7, np.empty(0, np.uint16), 1,
                              psd=np.array([[1, 2], [3, 4]], np.float32))
    (f,) = codec.FrameDecoder().feed(frame)
    assert f.message.data == b"" and f.message.psd_values().shape == (2, 2)


@pytest.mark.parametrize(
    ("msg", "version"),
    [
        (codec.Configure(1000, 1397, 12.5, True, psd_stream=True, counts=False), 2),
        (codec.Configure(10, 20, 1.0, False, counts=False), 2),
        (codec.Configure(10, 20, 1.0, True), 1),
        (codec.Info(3, 3, 12, 1397, 1000, 2.5, "LDS", protocol=2, psd_stream=True), 1),
        (codec.Info(3, 3, 12, 1397, 1000, 2.5, "LDS", protocol=2), 2),
        (codec.Line(3, b"\x01\x00", b"\x00" * 8, 2), 2),
    ],
)
def test_v2_round_trip(msg, version):
    (frame,) = codec.FrameDecoder().feed(codec.encode(msg, 9, version))
    assert frame.message == msg and frame.version == version


def test_v1_info_reads_as_protocol_1_without_psd_stream():
    # A version-1 scanner sends byte 3 of INFO as 0.
    payload = struct.pack("<BBBBIIf", 3, 3, 12, 0, 100, 100, 2.0) + b"\x01X"
    info = codec.decode_payload(codec.MsgType.INFO, payload)
    assert info.protocol == 1 and not info.psd_stream


def test_v2_configuration_needs_a_v2_frame():
    with pytest.raises(ValueError, match="version 2"):
        codec.encode(codec.Configure(1, 1, 1.0, True, psd_stream=True), 1, 1)
    with pytest.raises(ValueError, match="version-1 LINE"):
        codec.encode_line(0, np.zeros(2, np.uint16), 1, psd=np.zeros((1, 2)), version=1)
    with pytest.raises(ValueError, match="not one of"):
        codec.encode(codec.Start(), 1, 3)
    with pytest.raises(ValueError, match=r"shape \(P, 2\)"):
        codec.encode_line(0, np.zeros(2, np.uint16), 1, psd=np.zeros(3))


line_strategy = st.tuples(
    st.integers(0, 2**32 - 1),
    hnp.arrays(np.uint16, st.integers(0, 40)),
    st.one_of(st.none(), hnp.arrays(np.float32, st.tuples(st.integers(0, 20), st.just(2)))),
)


@settings(max_examples=200, deadline=None)
@given(st.lists(line_strategy, min_size=1, max_size=6), st.integers(1, 97))
def test_fuzz_v2_lines_survive_any_chunking(lines, chunk):
    stream = b"".join(
        codec.encode_line(i, c, s, psd=p, version=2) for s, (i, c, p) in enumerate(lines))
    dec = codec.FrameDecoder()
    got = []
    for at in range(0, len(stream), chunk):
        got += dec.feed(stream[at:at + chunk])
    assert len(got) == len(lines)
    for f, (i, c, p) in zip(got, lines, strict=True):
        assert f.message.index == i
        assert np.array_equal(f.message.values(), c)
        want = np.zeros((0, 2), np.float32) if p is None else p
        # Bit for bit, NaN payloads included.
        assert f.message.psd_values().tobytes() == want.astype("<f4").tobytes()


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=64), st.integers(0, len(LINE1_V2_SEQ5) - 1), st.integers(1, 255))
def test_fuzz_one_flipped_byte_never_yields_a_wrong_v2_line(prefix, pos, flip):
    bad = bytearray(LINE1_V2_SEQ5)
    bad[pos] ^= flip
    start = codec.encode(codec.Start(), 1)
    items = feed_all(codec.FrameDecoder(), prefix + bytes(bad) + start)
    frames = [f for f in items if not isinstance(f, ProtocolError)]
    assert [f for f in frames if isinstance(f.message, codec.Line)] == []
    assert codec.Start() in [f.message for f in frames]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=64), st.integers(0, 2**32 - 1))
def test_fuzz_v2_line_payloads_decode_or_raise_protocol_error(body, n_psd):
    payload = struct.pack("<II", 0, n_psd) + body
    head = struct.pack("<2sBBHHI", codec.SYNC, 2, 0x83, 1, 0, len(payload))
    frame = head + struct.pack("<I", zlib.crc32(head)) + payload + struct.pack(
        "<I", zlib.crc32(payload))
    dec = codec.FrameDecoder()
    try:
        (f,) = dec.feed(frame)
    except ProtocolError as exc:
        assert "PSD" in exc.message
        assert dec.buffered == 0
    else:
        assert len(f.message.psd) == 8 * n_psd and len(f.message.data) % 2 == 0

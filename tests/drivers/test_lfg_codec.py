"""LFG codec: literal frames (PROTOCOL.md examples), faulty bytes, encodings, fuzz."""

from __future__ import annotations

import binascii
import itertools
import struct
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.errors import ProtocolError
from drivers.lfg import codec
from drivers.lfg.codec import (
    Ack,
    Encoding,
    Err,
    Fill,
    Frame,
    FrameDecoder,
    Heartbeat,
    InfoReply,
    MsgType,
    SetImage,
    SetPattern,
    SetPixels,
    decode_message,
    encode_frame,
    encode_message,
)
from drivers.link import feed_all

FUZZ = settings(
    derandomize=True,
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)

H = bytes.fromhex

# The examples printed in drivers/lfg/PROTOCOL.md.
HEARTBEAT_1 = H("4c46010701000000000000 00d963 00000000".replace(" ", ""))
ACK_7_3 = H("4c460180010000000500000085d1070300000 0e384b766".replace(" ", ""))
FILL_128 = H("4c460105020000000100000 07f1b80ad6cba3f".replace(" ", ""))
PIX_COORDS = H(
    "4c46010203000000160000008da7ff000200000008000000020000000000010001000600 3077 24a0".replace(
        " ", ""
    )
)
PIX_BITMAP = H("4c46010203000000 0c00000081d4ff0102000000080000004002b314937a".replace(" ", ""))
PIX_RLE = H(
    "4c4601020300000013000000c81bff0202000000080000000500000001010c0101c7fdee58".replace(" ", "")
)
PATTERN = H("4c4601040400000005000000 66ba01000200ff4ee5c4d5".replace(" ", ""))
ERR_BIT = H("4c46 01ff0400000007000000dc470300030062697 4b6c52043".replace(" ", ""))


def _mask_2x8() -> np.ndarray:
    m = np.zeros((2, 8), dtype=bool)
    m[0, 1] = m[1, 6] = True
    return m


def _one(data: bytes) -> Frame:
    d = FrameDecoder()
    (frame,) = d.feed(data)
    assert d.buffered == 0
    return frame


def _decode_all(d: FrameDecoder, data: bytes) -> tuple[list[Frame], int]:
    """Feed ``data`` through every ProtocolError: the frames, and how many errors."""
    # Every error drops at least one byte, so this many items is the most there can be.
    most = d.buffered + len(data) + 2
    items = list(itertools.islice(feed_all(d, data), most + 1))
    assert len(items) <= most, "decoder made no progress"
    frames = [f for f in items if not isinstance(f, ProtocolError)]
    return frames, len(items) - len(frames)


@pytest.mark.parametrize(
    ("msg", "rid", "wire"),
    [
        (Heartbeat(), 1, HEARTBEAT_1),
        (Ack(7, 3), 1, ACK_7_3),
        (Fill(128), 2, FILL_128),
        (SetPixels(_mask_2x8(), 255, Encoding.COORDS), 3, PIX_COORDS),
        (SetPixels(_mask_2x8(), 255, Encoding.BITMAP), 3, PIX_BITMAP),
        (SetPixels(_mask_2x8(), 255, Encoding.RLE), 3, PIX_RLE),
        (SetPattern("gray", "u", 2, False, 255), 4, PATTERN),
        (Err(3, "bit"), 4, ERR_BIT),
    ],
)
def test_literal_frames_encode_and_decode(msg, rid, wire):
    assert encode_message(msg, rid) == wire
    frame = _one(wire)
    assert frame.request_id == rid
    assert decode_message(frame) == msg


def test_frame_layout_fields():
    frame = encode_frame(MsgType.FILL, 0x01020304, b"\x80")
    assert frame[:2] == b"LF" and frame[2] == 1 and frame[3] == 0x05
    assert struct.unpack_from("<II", frame, 4) == (0x01020304, 1)
    assert struct.unpack_from("<H", frame, 12)[0] == binascii.crc_hqx(frame[:12], 0xFFFF)
    assert struct.unpack_from("<I", frame, 15)[0] == zlib.crc32(b"\x80")
    assert len(frame) == codec.OVERHEAD + 1


def test_rle_example_runs_are_off_on_alternating():
    # 2x8 mask with pixels 1 and 14 lit: off 1, on 1, off 12, on 1, off 1.
    assert codec.rle_runs(_mask_2x8()).tolist() == [1, 1, 12, 1, 1]
    lit_first = np.ones((1, 3), dtype=bool)
    assert codec.rle_runs(lit_first).tolist() == [0, 3]


def test_info_reply_round_trip():
    msg = InfoReply((1080, 1920), (100, 100), 10.5, 3.0, "Xperia Z5 app")
    assert decode_message(_one(encode_message(msg, 9))) == msg


def test_set_image_compresses_only_when_it_pays():
    flat = np.full((64, 80), 7, dtype=np.uint8)
    noisy = np.random.default_rng(0).integers(0, 256, (64, 80), dtype=np.uint8)
    f_flat, f_noisy = encode_message(SetImage(flat), 1), encode_message(SetImage(noisy), 2)
    assert len(f_flat) < 200 and f_flat[codec.HEADER.size + 8] == 1
    assert len(f_noisy) == codec.OVERHEAD + 9 + noisy.size and f_noisy[codec.HEADER.size + 8] == 0
    for wire, image in ((f_flat, flat), (f_noisy, noisy)):
        out = decode_message(_one(wire))
        assert isinstance(out, SetImage) and np.array_equal(out.image, image)


def test_choose_encoding_picks_the_smallest():
    rng = np.random.default_rng(0)
    # Run lengths cost <= 4 bytes per isolated pixel, so the plain coordinate list
    # wins only for a handful of pixels megapixels apart.
    few = np.zeros((4000, 4000), dtype=bool)
    few[[10, 2000, 3990], [10, 2000, 3990]] = True
    grid = np.zeros((1080, 1920), dtype=bool)
    grid[40:1040:10, 460:1460:10] = True
    half = rng.random((1080, 1920)) < 0.5
    assert codec.choose_encoding(few)[0] is Encoding.COORDS
    assert codec.choose_encoding(grid) == (Encoding.RLE, 20207)
    assert codec.choose_encoding(half) == (Encoding.BITMAP, 1080 * 1920 // 8)
    for mask in (few, grid, half):
        enc, size = codec.choose_encoding(mask)
        sizes = {e: len(codec.encode_pixels(mask, e)[1]) for e in Encoding}
        assert sizes[enc] == size == min(sizes.values())


@pytest.mark.parametrize("value", [0, 1, 127, 128, 16383, 16384, 2**21, 2**28 - 1, 2**32 - 1])
def test_varint_boundaries(value):
    data = codec.varint_encode(np.array([value]))
    assert len(data) == 1 + sum(value >= 1 << (7 * k) for k in range(1, 5))
    assert codec.varint_decode(data, 1).tolist() == [value]


def test_varint_known_bytes():
    assert codec.varint_encode(np.array([1, 300, 0])) == b"\x01\xac\x02\x00"


# -- faulty bytes ---------------------------------------------------------------


def test_decoder_resynchronises_after_garbage():
    d = FrameDecoder()
    with pytest.raises(ProtocolError, match="dropped 8 byte") as info:
        d.feed(HEARTBEAT_1 + b"\x00garbage" + FILL_128)
    assert [decode_message(f) for f in info.value.frames] == [Heartbeat()]
    (frame,) = d.feed(b"")
    assert decode_message(frame) == Fill(128)
    assert d.discarded_bytes == 8


def test_decoder_byte_by_byte_and_lone_trailing_magic_byte():
    d = FrameDecoder()
    frames = []
    for b in FILL_128 + HEARTBEAT_1:
        frames += [decode_message(f) for f in d.feed(bytes([b]))]
    assert frames == [Fill(128), Heartbeat()]
    assert d.feed(b"L") == [] and d.buffered == 1


def _flip(data: bytes, index: int) -> bytes:
    b = bytearray(data)
    b[index] ^= 0x01
    return bytes(b)


@pytest.mark.parametrize(
    ("index", "why"),
    [
        (2, "header CRC"),  # version
        (5, "header CRC"),  # request id
        (9, "header CRC"),  # length
        (12, "header CRC"),  # the header CRC itself
        (14, "CRC mismatch in a FILL frame"),  # payload
        (16, "CRC mismatch"),  # payload CRC
    ],
)
def test_corrupted_frame_is_rejected_and_next_frame_survives(index, why):
    d = FrameDecoder()
    with pytest.raises(ProtocolError, match=why):
        d.feed(_flip(FILL_128, index) + HEARTBEAT_1)
    (frame,) = d.feed(b"")
    assert decode_message(frame) == Heartbeat()


def _raw_frame(version=1, msg_type=0x05, rid=1, length=1, payload=b"\x00") -> bytes:
    fields = struct.pack("<2sBBII", b"LF", version, msg_type, rid, length)
    head = fields + struct.pack("<H", codec._crc16(fields))
    return head + payload + struct.pack("<I", zlib.crc32(payload))


@pytest.mark.parametrize(
    ("wire", "why"),
    [
        (_raw_frame(version=2), "protocol version 2"),
        (_raw_frame(msg_type=0x42), "unknown frame type 0x42"),
        (_raw_frame(length=codec.MAX_PAYLOAD + 1, payload=b""), "exceeds the limit"),
    ],
)
def test_header_checks_reject_at_once(wire, why):
    d = FrameDecoder()
    with pytest.raises(ProtocolError, match=why):
        d.feed(wire)


@pytest.mark.parametrize(
    ("msg_type", "payload", "why"),
    [
        (MsgType.FILL, b"", "FILL payload is 0 bytes, expected 1"),
        (MsgType.HEARTBEAT, b"\x00", "expected 0"),
        (MsgType.SET_PATTERN, bytes([2, 0, 0, 0, 255]), "kind 2"),
        (MsgType.SET_PIXELS, struct.pack("<BBII", 255, 9, 2, 8), "unknown pixel encoding 9"),
        (MsgType.SET_PIXELS, struct.pack("<BBII", 255, 1, 2, 8) + b"\x00", "bitmap of 1 bytes"),
        (
            MsgType.SET_PIXELS,
            struct.pack("<BBII", 255, 0, 2, 8) + struct.pack("<IHH", 1, 2, 0),
            "outside the 2x8 display",
        ),
        (
            MsgType.SET_PIXELS,
            struct.pack("<BBII", 255, 2, 2, 8) + struct.pack("<I", 2) + b"\x01\x01",
            "sum to 2, the display has 16",
        ),
        (
            MsgType.SET_PIXELS,
            struct.pack("<BBII", 255, 2, 2, 8) + struct.pack("<I", 1) + b"\x90",
            "ends inside a varint",
        ),
        (MsgType.SET_PIXELS, struct.pack("<BBII", 255, 0, 0, 8) + b"\0" * 4, "outside 1..65535"),
        (MsgType.SET_IMAGE, struct.pack("<IIB", 2, 2, 1) + b"not zlib", "zlib data is corrupt"),
        (
            MsgType.SET_IMAGE,
            struct.pack("<IIB", 2, 2, 1) + zlib.compress(b"\0" * 1000),
            "exactly V\\*U",
        ),
        (MsgType.SET_IMAGE, struct.pack("<IIB", 2, 2, 0) + b"\0" * 3, "holds 3 pixels"),
        (MsgType.SET_IMAGE, struct.pack("<IIB", 2, 2, 7) + b"\0" * 4, "compression 7"),
        (MsgType.ERR, b"\x01", "ERR payload is 1 bytes"),
        (MsgType.INFO_REPLY, b"\x00" * 8, "needs at least"),
    ],
)
def test_bad_payloads_raise_protocol_error(msg_type, payload, why):
    with pytest.raises(ProtocolError, match=why):
        decode_message(Frame(int(msg_type), 1, payload))


def test_encoder_validates_its_input():
    with pytest.raises(ValueError, match=r"0\.\.255"):
        encode_message(Fill(256), 1)
    with pytest.raises(ValueError, match="2-D"):
        encode_message(SetPixels(np.zeros(5, dtype=bool)), 1)
    with pytest.raises(ValueError, match="uint8"):
        encode_message(SetImage(np.zeros((2, 2), dtype=np.float32)), 1)
    with pytest.raises(ValueError, match="kind"):
        encode_message(SetPattern("sine"), 1)
    with pytest.raises(ValueError, match="uint32"):
        encode_frame(MsgType.CLEAR, 2**32)


# -- properties and fuzz ----------------------------------------------------------


@FUZZ
@given(
    shape=st.tuples(st.integers(1, 24), st.integers(1, 40)),
    density=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**16),
)
def test_all_pixel_encodings_give_the_same_mask(shape, density, seed):
    mask = np.random.default_rng(seed).random(shape) < density
    decoded = []
    for enc in Encoding:
        out = decode_message(_one(encode_message(SetPixels(mask, 200, enc), 5)))
        assert out.encoding is enc and out.value == 200
        decoded.append(out.mask)
    for m in decoded:
        assert np.array_equal(m, mask)


@FUZZ
@given(st.lists(st.binary(min_size=0, max_size=64), max_size=20))
def test_arbitrary_bytes_never_hang_and_raise_only_protocol_error(chunks):
    d = FrameDecoder()
    for chunk in chunks:
        for frame in _decode_all(d, chunk)[0]:
            try:
                decode_message(frame)
            except ProtocolError:
                pass


@FUZZ
@given(msg_type=st.sampled_from(list(MsgType)), payload=st.binary(max_size=80))
def test_arbitrary_payloads_decode_or_raise_protocol_error(msg_type, payload):
    try:
        decode_message(_one(encode_frame(msg_type, 1, payload)))
    except ProtocolError:
        pass


@FUZZ
@given(
    garbage=st.lists(st.binary(max_size=30).map(lambda b: b.replace(b"L", b"")), max_size=6),
    values=st.lists(st.integers(0, 255), min_size=1, max_size=6),
)
def test_valid_frames_survive_interleaved_garbage(garbage, values):
    stream = b""
    for i, v in enumerate(values):
        stream += (garbage[i] if i < len(garbage) else b"") + encode_message(Fill(v), i + 1)
    frames, _ = _decode_all(FrameDecoder(), stream)
    assert [decode_message(f).value for f in frames] == values


def test_large_images_probe_before_compressing():
    rng = np.random.default_rng(0)
    noisy = rng.integers(0, 256, (600, 800), dtype=np.uint8)
    ramp = np.tile(np.arange(800, dtype=np.uint8), (600, 1))
    head = codec.HEADER.size + 8  # compression flag
    f_noisy, f_ramp = encode_message(SetImage(noisy), 1), encode_message(SetImage(ramp), 2)
    assert f_noisy[head] == 0 and len(f_noisy) == codec.OVERHEAD + 9 + noisy.size
    assert f_ramp[head] == 1 and len(f_ramp) < ramp.size // 20
    assert np.array_equal(decode_message(_one(f_ramp)).image, ramp)
    forced = decode_message(_one(encode_message(SetImage(noisy, compressed=True), 3)))
    assert forced.compressed and np.array_equal(forced.image, noisy)

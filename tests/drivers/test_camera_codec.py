"""Camera pixel formats: literal packed bytes, padding, round trips, copies."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.camera.codec import PIXEL_FORMATS, decode_frame, encode_frame, frame_bytes


@pytest.mark.parametrize(
    ("fmt", "raw", "pixels"),
    [
        ("Mono8", b"\x00\x7f\xff", [0, 127, 255]),
        ("Mono16", b"\x34\x12\xff\xff", [0x1234, 0xFFFF]),
        ("Mono12", b"\x34\x02\xff\x0f", [0x234, 0xFFF]),
        # GigE group packing: b0 = p0[11:4], b1 = p0[3:0] | p1[3:0] << 4, b2 = p1[11:4]
        ("Mono12Packed", b"\xab\x3c\x12", [0xABC, 0x123]),
        # PFNC LSB-first: p0 = b0 | (b1 & 0xF) << 8, p1 = b1 >> 4 | b2 << 4
        ("Mono12p", b"\xbc\x3a\x12", [0xABC, 0x123]),
        ("Mono10Packed", b"\xaa\x13\x55", [0x2AB, 0x155]),
        ("Mono10p", b"\xff\x03\x50\x95\xaa", [0x3FF, 0x000, 0x155, 0x2AA]),
    ],
)
def test_literal_layouts(fmt, raw, pixels):
    img = decode_frame(raw, fmt, len(pixels), 1)
    assert img.dtype == np.uint16 and img.shape == (1, len(pixels))
    assert img[0].tolist() == pixels
    assert encode_frame(img, fmt) == raw


def test_undefined_high_bits_are_masked():
    # Some cameras leave garbage above bit 11 in Mono12.
    assert decode_frame(b"\x34\xf2", "Mono12", 1, 1)[0, 0] == 0x234


def test_line_padding_is_skipped():
    raw = bytes([1, 2, 3, 99, 4, 5, 6, 99])
    img = decode_frame(raw, "Mono8", 3, 2, line_pitch=4)
    assert img.tolist() == [[1, 2, 3], [4, 5, 6]]
    packed = encode_frame(np.array([[0xABC, 0x123]]), "Mono12p")
    raw = packed + b"\0\0" + packed + b"\0\0"
    assert decode_frame(raw, "Mono12p", 2, 2, line_pitch=5).tolist() == [[0xABC, 0x123]] * 2


def test_offset_and_odd_pixel_count():
    img = np.array([[1, 2, 3], [4, 5, 4095]], dtype=np.uint16)
    for fmt in ("Mono12Packed", "Mono12p", "Mono10p"):
        vals = img % (1 << PIXEL_FORMATS[fmt].bits)
        raw = b"\xee" * 7 + encode_frame(vals[:, :3], fmt)
        assert np.array_equal(decode_frame(raw, fmt, 3, 2, offset=7), vals)
        odd = encode_frame(vals[:1], fmt)  # 3 pixels: a partial group
        assert len(odd) == frame_bytes(fmt, 3)
        assert np.array_equal(decode_frame(odd, fmt, 3, 1), vals[:1])


@pytest.mark.parametrize("fmt", sorted(PIXEL_FORMATS))
def test_round_trip_and_result_owns_its_memory(fmt):
    bits = PIXEL_FORMATS[fmt].bits
    img = np.random.default_rng(0).integers(0, 1 << bits, (48, 64), dtype=np.uint16)
    raw = np.frombuffer(encode_frame(img, fmt), dtype=np.uint8).copy()
    assert raw.size == frame_bytes(fmt, img.size)
    out = decode_frame(raw, fmt, 64, 48)
    assert np.array_equal(out, img)
    assert not np.shares_memory(out, raw)
    raw[:] = 0  # the producer re-uses its buffer: our frame must not change
    assert np.array_equal(out, img)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: decode_frame(b"\0" * 10, "RGB8", 2, 1), "not a supported monochrome"),
        (lambda: decode_frame(b"\0" * 3, "Mono16", 2, 1), "too short"),
        (lambda: decode_frame(b"\0" * 8, "Mono8", 3, 2, line_pitch=2), "shorter than a line"),
        (lambda: decode_frame(b"\0" * 5, "Mono8", 3, 2, line_pitch=4), "too short"),
        (lambda: decode_frame(b"", "Mono8", 0, 1), "at least 1x1"),
        (lambda: encode_frame(np.array([[4096]]), "Mono12"), "does not fit 12-bit"),
        (lambda: encode_frame(np.zeros(3, dtype=np.uint16), "Mono8"), r"\(H, W\)"),
    ],
)
def test_validation(call, match):
    with pytest.raises(ValueError, match=match):
        call()

"""Sans-IO codec of the light-field generator's TCP protocol (``PROTOCOL.md``).

Thesis 3.3: a client sends the display app "a set of pixel coordinates
corresponding to the requested light field". This module turns messages into
bytes and bytes into messages and does no I/O, so it is tested with literal
byte strings, shared by the driver (``drivers.lfg.device``) and the simulator
(``sim.devices.lfg``), and fuzzed.

Design choices:

- Every frame carries magic, version, type, request id, payload length, a
  CRC-16 of that header and a CRC-32 of the payload. The header check lets the
  decoder reject a corrupted length at once instead of waiting for megabytes
  that never come. The stream decoder resynchronises on the magic after
  garbage and raises :class:`~drivers.errors.ProtocolError` for each bad
  stretch it drops, then goes on with the next good frame.
- Pixel sets travel in whichever of three encodings is smallest for the set at
  hand — coordinate list, packed bitmap, or varint run lengths — chosen by
  :func:`choose_encoding` from exact sizes, so a 10 000-pixel calibration set,
  a stripe pattern and a random half-lit mask are all compact.
- Images are zlib-compressed only when that saves at least 10 %.
"""

from __future__ import annotations

import binascii
import enum
import struct
import zlib
from dataclasses import dataclass, field

import numpy as np

from drivers.errors import ProtocolError
from drivers.link import collect

from .patterns import AXES, KINDS

__all__ = [
    "ERROR_CODES",
    "HEADER",
    "MAGIC",
    "MAX_PAYLOAD",
    "VERSION",
    "Ack",
    "Clear",
    "Encoding",
    "Err",
    "ErrorCode",
    "Fill",
    "Frame",
    "FrameDecoder",
    "Heartbeat",
    "InfoReply",
    "InfoRequest",
    "Message",
    "MsgType",
    "SetImage",
    "SetPattern",
    "SetPixels",
    "choose_encoding",
    "decode_message",
    "decode_pixels",
    "encode_frame",
    "encode_message",
    "encode_pixels",
    "message_type",
    "rle_runs",
    "varint_decode",
    "varint_encode",
]

MAGIC = b"LF"
VERSION = 1
# magic(2s) version(B) type(B) request_id(I) payload_length(I) header_crc16(H);
# the payload's CRC-32 (I) trails the payload.
HEADER = struct.Struct("<2sBBIIH")
_HEAD_FIELDS = struct.Struct("<2sBBII")
CRC = struct.Struct("<I")
OVERHEAD = HEADER.size + CRC.size
# A 3840x2160 uint8 image is 8.3 MB raw; 32 MiB bounds memory for a corrupt length field.
MAX_PAYLOAD = 32 * 1024 * 1024
MAX_DISPLAY_SIDE = 65535  # coordinates travel as uint16

_DEVICE = "lfg"


class MsgType(enum.IntEnum):
    """Frame types; replies have the high bit set."""

    INFO = 0x01
    SET_PIXELS = 0x02
    SET_IMAGE = 0x03
    SET_PATTERN = 0x04
    FILL = 0x05
    CLEAR = 0x06
    HEARTBEAT = 0x07
    ACK = 0x80
    INFO_REPLY = 0x81
    ERR = 0xFF


class Encoding(enum.IntEnum):
    """How a SET_PIXELS payload encodes its pixel set."""

    COORDS = 0  # count u32, then count x (row u16, col u16)
    BITMAP = 1  # V*U bits, row-major, most significant bit first (numpy.packbits)
    RLE = 2  # count u32, then count varints: alternating off/on run lengths, off first


class ErrorCode(enum.IntEnum):
    """Codes of ERR replies."""

    UNKNOWN_TYPE = 1
    BAD_PAYLOAD = 2
    OUT_OF_RANGE = 3
    BUSY = 4
    DISPLAY_FAULT = 5
    UNSUPPORTED_VERSION = 6
    BAD_FRAME = 7


# meaning, what to do
ERROR_CODES: dict[int, tuple[str, str]] = {
    ErrorCode.UNKNOWN_TYPE: (
        "the generator does not know this message type",
        "update the display app or the driver so their protocol versions match",
    ),
    ErrorCode.BAD_PAYLOAD: (
        "the generator could not parse the message payload",
        "this is a driver bug or a corrupted link; report it with the request",
    ),
    ErrorCode.OUT_OF_RANGE: (
        "a value is outside what the display supports (size, coordinate, bit index)",
        "check the request against LfgInfo (display size, code bits per axis)",
    ),
    ErrorCode.BUSY: (
        "the generator is busy and dropped the request",
        "retry after a short pause",
    ),
    ErrorCode.DISPLAY_FAULT: (
        "the display app failed to show the pattern",
        "check the display device (screen on, app in foreground), then reconnect",
    ),
    ErrorCode.UNSUPPORTED_VERSION: (
        "the generator does not speak this protocol version",
        "update the display app or the driver",
    ),
    ErrorCode.BAD_FRAME: (
        "the generator received a corrupted frame (CRC, length or magic)",
        "check the network link; the request was not executed",
    ),
}


def _perr(message: str, hint: str | None = None) -> ProtocolError:
    return ProtocolError(message, device=_DEVICE, hint=hint)


# ---------------------------------------------------------------------------
# Framing


@dataclass(frozen=True)
class Frame:
    """One validated frame: its type, request id and raw payload."""

    type: int
    request_id: int
    payload: bytes


def encode_frame(msg_type: int, request_id: int, payload: bytes = b"") -> bytes:
    """Frame a payload: header, payload, CRC-32 over both."""
    if not 0 <= request_id <= 0xFFFFFFFF:
        raise ValueError(f"request id {request_id} does not fit in uint32")
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds the {MAX_PAYLOAD}-byte limit")
    fields = _HEAD_FIELDS.pack(MAGIC, VERSION, int(msg_type), request_id, len(payload))
    head = fields + struct.pack("<H", _crc16(fields))
    return b"".join((head, payload, CRC.pack(zlib.crc32(payload))))


def _crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF), as binascii.crc_hqx computes it."""
    return binascii.crc_hqx(data, 0xFFFF)


class FrameDecoder:
    """Stream decoder (a :class:`drivers.link.FrameCodec`): ``feed(bytes)`` returns
    the complete, valid frames found so far.

    When it meets bytes that cannot be a frame (no magic, unknown version or
    type, oversize length, CRC mismatch) it drops them up to the next candidate
    magic and raises :class:`ProtocolError` (the good frames before them in
    its ``frames``); ``feed(b"")`` continues with the rest of the stream.
    Memory stays bounded: at most one maximal frame is buffered.
    """

    def __init__(self, *, max_payload: int = MAX_PAYLOAD) -> None:
        self._buf = bytearray()
        self._max_payload = max_payload
        self.discarded_bytes = 0
        self.bad_frames = 0

    def feed(self, data: bytes) -> list[Frame]:
        """Append received bytes; return every frame they complete, in order."""
        self._buf += data
        return collect(self._next_frame)

    @property
    def buffered(self) -> int:
        """Bytes held waiting for the rest of a frame."""
        return len(self._buf)

    def _drop(self, n: int, why: str) -> ProtocolError:
        del self._buf[:n]
        self.discarded_bytes += n
        self.bad_frames += 1
        return _perr(
            f"dropped {n} byte(s) from the stream: {why}",
            "the link corrupts or injects data; the decoder resynchronised on the next frame",
        )

    def _skip_to_magic(self, start: int) -> int:
        """Index of the next possible magic at or after ``start`` (may be a lone trailing 'L')."""
        idx = self._buf.find(MAGIC, start)
        if idx >= 0:
            return idx
        # Keep a trailing first magic byte: the second may arrive in the next chunk.
        if self._buf.endswith(MAGIC[:1]) and len(self._buf) > start:
            return len(self._buf) - 1
        return len(self._buf)

    def _next_frame(self) -> Frame | None:
        """Next valid frame, ``None`` if incomplete; ProtocolError after dropping bad bytes."""
        buf = self._buf
        if not buf:
            return None
        idx = self._skip_to_magic(0)
        if idx > 0:
            raise self._drop(idx, "no frame magic b'LF'")
        if len(buf) < HEADER.size:
            return None
        _magic, version, msg_type, request_id, length, head_crc = HEADER.unpack_from(buf)
        if head_crc != _crc16(bytes(buf[: _HEAD_FIELDS.size])):
            raise self._drop(self._skip_to_magic(1), "header CRC-16 mismatch")
        if version != VERSION:
            raise self._drop(
                self._skip_to_magic(1), f"protocol version {version}, this codec speaks {VERSION}"
            )
        if msg_type not in _KNOWN_TYPES:
            raise self._drop(self._skip_to_magic(1), f"unknown frame type 0x{msg_type:02x}")
        if length > self._max_payload:
            raise self._drop(
                self._skip_to_magic(1),
                f"payload length {length} exceeds the limit of {self._max_payload} bytes",
            )
        total = HEADER.size + length + CRC.size
        if len(buf) < total:
            return None
        payload = bytes(buf[HEADER.size : HEADER.size + length])
        (crc,) = CRC.unpack_from(buf, HEADER.size + length)
        expected = zlib.crc32(payload)
        if crc != expected:
            raise self._drop(
                self._skip_to_magic(1),
                f"CRC mismatch in a {MsgType(msg_type).name} frame "
                f"(request {request_id}): got 0x{crc:08x}, computed 0x{expected:08x}",
            )
        del buf[:total]
        return Frame(msg_type, request_id, payload)


_KNOWN_TYPES = frozenset(int(t) for t in MsgType)


# ---------------------------------------------------------------------------
# Varints and pixel-set encodings


def varint_encode(values: np.ndarray) -> bytes:
    """LEB128 (7 bits per byte, low group first, high bit = more) of uint32 values."""
    v = np.asarray(values, dtype=np.uint64).ravel()
    if v.size == 0:
        return b""
    if int(v.max()) > 0xFFFFFFFF:
        raise ValueError("varint values must fit in uint32")
    nbytes = np.ones(v.shape, np.int64)
    for k in range(1, 5):
        nbytes += v >= (1 << (7 * k))
    starts = np.concatenate(([0], np.cumsum(nbytes)[:-1]))
    total = int(nbytes.sum())
    owner = np.repeat(np.arange(v.size), nbytes)
    pos = np.arange(total) - starts[owner]
    groups = (v[owner] >> (7 * pos).astype(np.uint64)) & np.uint64(0x7F)
    more = pos < (nbytes[owner] - 1)
    out = groups.astype(np.uint8) | (more.astype(np.uint8) << 7)
    return out.tobytes()


def varint_decode(data: bytes, count: int) -> np.ndarray:
    """Decode exactly ``count`` uint32 varints that fill ``data``; ProtocolError otherwise."""
    b = np.frombuffer(data, dtype=np.uint8)
    if count == 0:
        if b.size:
            raise _perr(f"{b.size} byte(s) after an empty run-length list")
        return np.zeros(0, dtype=np.int64)
    if b.size == 0 or b[-1] & 0x80:
        raise _perr("run-length data ends inside a varint")
    ends = np.flatnonzero((b & 0x80) == 0)
    if ends.size != count:
        raise _perr(f"run-length data holds {ends.size} varints, header says {count}")
    starts = np.concatenate(([0], ends[:-1] + 1))
    lengths = ends - starts + 1
    if int(lengths.max()) > 5:
        raise _perr("a run-length varint is longer than 5 bytes")
    owner = np.repeat(np.arange(count), lengths)
    pos = np.arange(b.size) - starts[owner]
    vals = (b & 0x7F).astype(np.uint64) << (7 * pos).astype(np.uint64)
    out = np.add.reduceat(vals, starts)
    if int(out.max()) > 0xFFFFFFFF:
        raise _perr("a run length exceeds uint32")
    return out.astype(np.int64)


def rle_runs(mask: np.ndarray) -> np.ndarray:
    """Alternating off/on run lengths of a flattened bool mask (first run is 'off', may be 0)."""
    flat = np.ascontiguousarray(mask, dtype=bool).ravel()
    if flat.size == 0:
        return np.zeros(0, dtype=np.int64)
    edges = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    bounds = np.concatenate(([0], edges, [flat.size]))
    runs = np.diff(bounds)
    if flat[0]:
        runs = np.concatenate(([0], runs))
    return runs.astype(np.int64)


def _varint_size(values: np.ndarray) -> int:
    v = np.asarray(values, dtype=np.uint64)
    return int(v.size + sum(int((v >= (1 << (7 * k))).sum()) for k in range(1, 5)))


def choose_encoding(mask: np.ndarray) -> tuple[Encoding, int]:
    """The smallest encoding of a pixel set and its body size in bytes.

    Parameters
    ----------
    mask : ndarray of bool, shape (V, U)

    Returns
    -------
    (Encoding, int)
        Ties prefer COORDS, then BITMAP (cheapest to decode).
    """
    flat = np.ascontiguousarray(mask, dtype=bool).ravel()
    count = int(np.count_nonzero(flat))
    sizes = {Encoding.COORDS: 4 + 4 * count, Encoding.BITMAP: (flat.size + 7) // 8}
    # Each run costs at least one byte: skip the exact RLE size when even that loses.
    n_runs = int(np.count_nonzero(flat[1:] != flat[:-1])) + 1 + int(flat[:1].any())
    if 4 + n_runs < min(sizes.values()):
        sizes[Encoding.RLE] = 4 + _varint_size(rle_runs(flat))
    best = min(sizes, key=lambda e: (sizes[e], int(e)))
    return best, sizes[best]


def encode_pixels(mask: np.ndarray, encoding: Encoding | None = None) -> tuple[Encoding, bytes]:
    """Encode a bool (V, U) pixel set; ``encoding=None`` picks the smallest."""
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ValueError(f"pixel mask must be 2-D (V, U), got shape {mask.shape}")
    if encoding is None:
        encoding, _ = choose_encoding(mask)
    encoding = Encoding(encoding)
    if encoding is Encoding.COORDS:
        rows, cols = np.nonzero(mask)
        pairs = np.empty((rows.size, 2), dtype="<u2")
        pairs[:, 0] = rows
        pairs[:, 1] = cols
        return encoding, struct.pack("<I", rows.size) + pairs.tobytes()
    if encoding is Encoding.BITMAP:
        return encoding, np.packbits(mask.ravel(), bitorder="big").tobytes()
    runs = rle_runs(mask)
    return encoding, struct.pack("<I", runs.size) + varint_encode(runs)


def decode_pixels(encoding: int, body: bytes, shape: tuple[int, int]) -> np.ndarray:
    """Decode a pixel-set body into a bool (V, U) mask; ProtocolError on any inconsistency."""
    v_len, u_len = shape
    n = v_len * u_len
    if encoding == Encoding.COORDS:
        if len(body) < 4:
            raise _perr("coordinate list shorter than its count field")
        (count,) = struct.unpack_from("<I", body)
        if len(body) != 4 + 4 * count:
            raise _perr(f"coordinate list of {len(body) - 4} bytes does not hold {count} pairs")
        pairs = np.frombuffer(body, dtype="<u2", offset=4).reshape(count, 2)
        rows = pairs[:, 0].astype(np.int64)
        cols = pairs[:, 1].astype(np.int64)
        if count and (int(rows.max()) >= v_len or int(cols.max()) >= u_len):
            raise _perr(
                f"coordinate outside the {v_len}x{u_len} display "
                f"(max row {int(rows.max())}, max col {int(cols.max())})"
            )
        mask = np.zeros(n, dtype=bool)
        mask[rows * u_len + cols] = True
        return mask.reshape(v_len, u_len)
    if encoding == Encoding.BITMAP:
        if len(body) != (n + 7) // 8:
            raise _perr(
                f"bitmap of {len(body)} bytes, a {v_len}x{u_len} display needs {(n + 7) // 8}"
            )
        bits = np.unpackbits(np.frombuffer(body, dtype=np.uint8), count=n, bitorder="big")
        return bits.astype(bool).reshape(v_len, u_len)
    if encoding == Encoding.RLE:
        if len(body) < 4:
            raise _perr("run-length list shorter than its count field")
        (count,) = struct.unpack_from("<I", body)
        if count > len(body) - 4:
            raise _perr(f"run-length count {count} exceeds the {len(body) - 4} data bytes")
        runs = varint_decode(body[4:], count)
        if int(runs.sum()) != n:
            raise _perr(f"run lengths sum to {int(runs.sum())}, the display has {n} pixels")
        states = (np.arange(runs.size) % 2).astype(bool)
        return np.repeat(states, runs).reshape(v_len, u_len)
    raise _perr(f"unknown pixel encoding {encoding}")


# ---------------------------------------------------------------------------
# Messages


@dataclass(frozen=True)
class InfoRequest:
    """Ask for the display and lens geometry."""


@dataclass(frozen=True)
class InfoReply:
    """Geometry of the generator (thesis 3.1): display V x U, microlens grid, pitch, f_ML."""

    display: tuple[int, int]
    lens_grid: tuple[int, int]
    lens_pitch_px: float
    f_ml_mm: float
    model: str = ""


@dataclass(frozen=True, eq=False)
class SetPixels:
    """Light exactly the pixels of ``mask`` at ``value``; all others go dark."""

    mask: np.ndarray  # bool (V, U)
    value: int = 255
    encoding: Encoding | None = None  # None: smallest; set on decode

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, SetPixels)
            and self.value == other.value
            and np.array_equal(self.mask, other.mask)
        )


@dataclass(frozen=True, eq=False)
class SetImage:
    """Show a grey-level image, uint8 (V, U)."""

    image: np.ndarray
    compressed: bool | None = None  # None: zlib when it saves >= 10 %; set on decode

    def __eq__(self, other: object) -> bool:
        return isinstance(other, SetImage) and np.array_equal(self.image, other.image)


@dataclass(frozen=True)
class SetPattern:
    """Show a coded stripe pattern (``drivers.lfg.patterns``), lit pixels at ``value``."""

    kind: str = "gray"
    axis: str = "u"
    bit: int = 0
    inverted: bool = False
    value: int = 255


@dataclass(frozen=True)
class Fill:
    """Set every pixel to ``value``."""

    value: int


@dataclass(frozen=True)
class Clear:
    """Set every pixel to 0 (dark)."""


@dataclass(frozen=True)
class Heartbeat:
    """Liveness probe; answered with an ACK."""


@dataclass(frozen=True)
class Ack:
    """Success reply: the request's type and the display's frame counter after it."""

    acked_type: int
    display_seq: int


@dataclass(frozen=True)
class Err:
    """Error reply with a code from :class:`ErrorCode` and a human text."""

    code: int
    message: str = ""
    meaning: str = field(default="", compare=False)


Message = (
    InfoRequest
    | InfoReply
    | SetPixels
    | SetImage
    | SetPattern
    | Fill
    | Clear
    | Heartbeat
    | Ack
    | Err
)

_ZLIB_PROBE = 1 << 16
_INFO = struct.Struct("<IIIIddH")
_PIXELS_HEAD = struct.Struct("<BBII")  # value, encoding, V, U
_IMAGE_HEAD = struct.Struct("<IIB")  # V, U, compression (0 raw, 1 zlib)
_PATTERN = struct.Struct("<BBBBB")  # kind, axis, bit, inverted, value
_ACK = struct.Struct("<BI")
_ERR_HEAD = struct.Struct("<HH")


def _u8(value: int, what: str) -> int:
    value = int(value)
    if not 0 <= value <= 255:
        raise ValueError(f"{what} must be 0..255, got {value}")
    return value


def _shape(shape: tuple[int, int]) -> tuple[int, int]:
    v_len, u_len = (int(x) for x in shape)
    if not (1 <= v_len <= MAX_DISPLAY_SIDE and 1 <= u_len <= MAX_DISPLAY_SIDE):
        raise ValueError(f"display {v_len}x{u_len} outside 1..{MAX_DISPLAY_SIDE} per side")
    return v_len, u_len


def _payload(msg: Message) -> tuple[MsgType, bytes]:
    if isinstance(msg, InfoRequest):
        return MsgType.INFO, b""
    if isinstance(msg, InfoReply):
        name = msg.model.encode("utf-8")[:1024]
        v_len, u_len = _shape(msg.display)
        head = _INFO.pack(
            v_len,
            u_len,
            *(int(x) for x in msg.lens_grid),
            msg.lens_pitch_px,
            msg.f_ml_mm,
            len(name),
        )
        return MsgType.INFO_REPLY, head + name
    if isinstance(msg, SetPixels):
        mask = np.asarray(msg.mask, dtype=bool)
        if mask.ndim != 2:
            raise ValueError(f"pixel mask must be 2-D (V, U), got shape {mask.shape}")
        v_len, u_len = _shape(mask.shape)
        encoding, body = encode_pixels(mask, msg.encoding)
        head = _PIXELS_HEAD.pack(_u8(msg.value, "pixel value"), int(encoding), v_len, u_len)
        return MsgType.SET_PIXELS, head + body
    if isinstance(msg, SetImage):
        image = np.asarray(msg.image)
        if image.ndim != 2 or image.dtype != np.uint8:
            raise ValueError(f"image must be uint8 (V, U), got {image.dtype} {image.shape}")
        v_len, u_len = _shape(image.shape)
        raw = np.ascontiguousarray(image).tobytes()
        compressed = msg.compressed
        body = raw
        if compressed is None and len(raw) > 4 * _ZLIB_PROBE:
            # Probe a slice first: noise-like images would cost a full compression for nothing.
            mid = len(raw) // 2
            probe = raw[mid : mid + _ZLIB_PROBE]
            if len(zlib.compress(probe, 1)) > 0.95 * len(probe):
                compressed = False
        if compressed is None or compressed:
            packed = zlib.compress(raw, 1)
            if compressed or len(packed) <= 0.9 * len(raw):
                body, compressed = packed, True
            else:
                compressed = False
        return MsgType.SET_IMAGE, _IMAGE_HEAD.pack(v_len, u_len, int(bool(compressed))) + body
    if isinstance(msg, SetPattern):
        if msg.kind not in KINDS:
            raise ValueError(f"pattern kind must be one of {KINDS}, got {msg.kind!r}")
        if msg.axis not in AXES:
            raise ValueError(f"pattern axis must be one of {AXES}, got {msg.axis!r}")
        body = _PATTERN.pack(
            KINDS.index(msg.kind),
            AXES.index(msg.axis),
            _u8(msg.bit, "bit index"),
            int(bool(msg.inverted)),
            _u8(msg.value, "pixel value"),
        )
        return MsgType.SET_PATTERN, body
    if isinstance(msg, Fill):
        return MsgType.FILL, bytes([_u8(msg.value, "fill value")])
    if isinstance(msg, Clear):
        return MsgType.CLEAR, b""
    if isinstance(msg, Heartbeat):
        return MsgType.HEARTBEAT, b""
    if isinstance(msg, Ack):
        return MsgType.ACK, _ACK.pack(msg.acked_type & 0xFF, msg.display_seq & 0xFFFFFFFF)
    if isinstance(msg, Err):
        text = msg.message.encode("utf-8")[:4096]
        return MsgType.ERR, _ERR_HEAD.pack(msg.code, len(text)) + text
    raise TypeError(f"not an LFG message: {msg!r}")


_TYPE_OF: dict[type, MsgType] = {
    InfoRequest: MsgType.INFO,
    InfoReply: MsgType.INFO_REPLY,
    SetPixels: MsgType.SET_PIXELS,
    SetImage: MsgType.SET_IMAGE,
    SetPattern: MsgType.SET_PATTERN,
    Fill: MsgType.FILL,
    Clear: MsgType.CLEAR,
    Heartbeat: MsgType.HEARTBEAT,
    Ack: MsgType.ACK,
    Err: MsgType.ERR,
}


def message_type(msg: Message) -> MsgType:
    """The frame type that carries ``msg``."""
    try:
        return _TYPE_OF[type(msg)]
    except KeyError:
        raise TypeError(f"not an LFG message: {msg!r}") from None


def encode_message(msg: Message, request_id: int) -> bytes:
    """One framed message."""
    msg_type, payload = _payload(msg)
    return encode_frame(msg_type, request_id, payload)


def _expect_len(frame: Frame, n: int) -> None:
    if len(frame.payload) != n:
        raise _perr(
            f"{MsgType(frame.type).name} payload is {len(frame.payload)} bytes, expected {n}"
        )


def decode_message(frame: Frame) -> Message:
    """Parse a frame's payload; ProtocolError if it does not match its type."""
    t, p = frame.type, frame.payload
    if t in (MsgType.INFO, MsgType.CLEAR, MsgType.HEARTBEAT):
        _expect_len(frame, 0)
        empty: dict[MsgType, type[InfoRequest | Clear | Heartbeat]] = {
            MsgType.INFO: InfoRequest, MsgType.CLEAR: Clear, MsgType.HEARTBEAT: Heartbeat}
        return empty[MsgType(t)]()
    if t == MsgType.INFO_REPLY:
        if len(p) < _INFO.size:
            raise _perr(f"INFO_REPLY payload is {len(p)} bytes, needs at least {_INFO.size}")
        v_len, u_len, rows, cols, pitch, f_ml, n = _INFO.unpack_from(p)
        _expect_len(frame, _INFO.size + n)
        try:
            model = p[_INFO.size :].decode("utf-8")
        except UnicodeDecodeError as exc:
            raise _perr("INFO_REPLY model name is not UTF-8") from exc
        if not (v_len and u_len) or max(v_len, u_len) > MAX_DISPLAY_SIDE:
            raise _perr(f"INFO_REPLY display {v_len}x{u_len} outside 1..{MAX_DISPLAY_SIDE}")
        return InfoReply((v_len, u_len), (rows, cols), pitch, f_ml, model)
    if t == MsgType.SET_PIXELS:
        if len(p) < _PIXELS_HEAD.size:
            raise _perr(f"SET_PIXELS payload is {len(p)} bytes, header needs {_PIXELS_HEAD.size}")
        value, encoding, v_len, u_len = _PIXELS_HEAD.unpack_from(p)
        if not (v_len and u_len) or max(v_len, u_len) > MAX_DISPLAY_SIDE:
            raise _perr(f"SET_PIXELS display {v_len}x{u_len} outside 1..{MAX_DISPLAY_SIDE}")
        if encoding not in tuple(Encoding):
            raise _perr(f"unknown pixel encoding {encoding}")
        mask = decode_pixels(encoding, p[_PIXELS_HEAD.size :], (v_len, u_len))
        return SetPixels(mask, value, Encoding(encoding))
    if t == MsgType.SET_IMAGE:
        if len(p) < _IMAGE_HEAD.size:
            raise _perr(f"SET_IMAGE payload is {len(p)} bytes, header needs {_IMAGE_HEAD.size}")
        v_len, u_len, comp = _IMAGE_HEAD.unpack_from(p)
        if not (v_len and u_len) or max(v_len, u_len) > MAX_DISPLAY_SIDE:
            raise _perr(f"SET_IMAGE display {v_len}x{u_len} outside 1..{MAX_DISPLAY_SIDE}")
        n = v_len * u_len
        body = p[_IMAGE_HEAD.size :]
        if comp == 1:
            # Bound the output: a zlib bomb must not allocate more than the image.
            d = zlib.decompressobj()
            try:
                raw = d.decompress(body, n)
            except zlib.error as exc:
                raise _perr(f"SET_IMAGE zlib data is corrupt: {exc}") from exc
            if d.unconsumed_tail or not d.eof:
                raise _perr("SET_IMAGE zlib data does not decompress to exactly V*U bytes")
        elif comp == 0:
            raw = body
        else:
            raise _perr(f"unknown SET_IMAGE compression {comp}")
        if len(raw) != n:
            raise _perr(f"SET_IMAGE holds {len(raw)} pixels, {v_len}x{u_len} needs {n}")
        image = np.frombuffer(raw, dtype=np.uint8).reshape(v_len, u_len).copy()
        return SetImage(image, bool(comp))
    if t == MsgType.SET_PATTERN:
        _expect_len(frame, _PATTERN.size)
        kind, axis, bit, inverted, value = _PATTERN.unpack(p)
        if kind >= len(KINDS) or axis >= len(AXES) or inverted > 1:
            raise _perr(f"SET_PATTERN kind {kind}, axis {axis}, inverted {inverted} not defined")
        return SetPattern(KINDS[kind], AXES[axis], bit, bool(inverted), value)
    if t == MsgType.FILL:
        _expect_len(frame, 1)
        return Fill(p[0])
    if t == MsgType.ACK:
        _expect_len(frame, _ACK.size)
        return Ack(*_ACK.unpack(p))
    if t == MsgType.ERR:
        if len(p) < _ERR_HEAD.size:
            raise _perr(f"ERR payload is {len(p)} bytes, needs at least {_ERR_HEAD.size}")
        code, n = _ERR_HEAD.unpack_from(p)
        _expect_len(frame, _ERR_HEAD.size + n)
        text = p[_ERR_HEAD.size :].decode("utf-8", errors="replace")
        meaning = ERROR_CODES.get(code, (f"unknown error code {code}", ""))[0]
        return Err(code, text, meaning)
    raise _perr(f"unknown frame type 0x{t:02x}")

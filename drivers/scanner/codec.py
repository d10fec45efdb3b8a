"""Sans-IO codec for the laser deflection scanner's binary protocol.

Bytes in, messages out, and messages in, bytes out: no sockets, no threads, no
clock. Everything the driver and the simulator put on the wire goes through
``encode`` and comes back through ``FrameDecoder.feed``, so the codec is tested
with literal byte strings (good and faulty) and fuzzed on its own.

Design choice: every frame carries *two* checks. A CRC-32 over the 12-byte
header lets the decoder tell a real frame start from a sync word that happens
to occur inside line data or line noise, so it resynchronises immediately
instead of waiting for a bogus length's worth of bytes; a CRC-32 over the
payload then rejects a frame whose header is intact but whose body is not.
The wire format is described in ``drivers/scanner/PROTOCOL.md``.
"""

from __future__ import annotations

import enum
import struct
import zlib
from dataclasses import dataclass

import numpy as np

from drivers.errors import ProtocolError

__all__ = [
    "DEFAULT_MAX_PAYLOAD",
    "HEADER_SIZE",
    "SYNC",
    "TRAILER_SIZE",
    "VERSION",
    "Ack",
    "Configure",
    "Done",
    "Error",
    "ErrorCode",
    "FrameDecoder",
    "GetInfo",
    "Info",
    "Line",
    "Message",
    "MsgType",
    "Start",
    "Stop",
    "decode_payload",
    "encode",
    "encode_line",
]

SYNC = b"\xa5\x5c"
VERSION = 1
#: sync(2) version(1) type(1) seq(2) flags(2) length(4) header_crc(4)
_HEADER = struct.Struct("<2sBBHHI")
HEADER_SIZE = _HEADER.size + 4
TRAILER_SIZE = 4
#: Largest payload the decoder accepts: a 9×9-bin line of 16 000 points is 2.6 MB.
DEFAULT_MAX_PAYLOAD = 4 * 1024 * 1024
_DEVICE = "scanner"


class MsgType(enum.IntEnum):
    """Frame types. Host → scanner below 0x80, scanner → host from 0x80."""

    GET_INFO = 0x01
    CONFIGURE = 0x02
    START = 0x03
    STOP = 0x04
    INFO = 0x81
    ACK = 0x82
    LINE = 0x83
    DONE = 0x84
    ERROR = 0x85


class ErrorCode(enum.IntEnum):
    """Codes in an ERROR frame (scanner → host)."""

    UNKNOWN = 0x00
    BAD_FRAME = 0x01  # the scanner could not decode a host frame (CRC, length)
    BAD_COMMAND = 0x02  # a command the scanner does not know or that is out of order
    CONFIG_RANGE = 0x03  # CONFIGURE asked for more lines/points than the scanner has
    NOT_CONFIGURED = 0x04  # START before a valid CONFIGURE
    BUSY = 0x05  # command not allowed while scanning
    LASER_FAULT = 0x10  # laser interlock or power fault: the scan was aborted
    MIRROR_FAULT = 0x11  # polygon mirror lost sync: the scan was aborted
    DETECTOR_OVERRUN = 0x12  # detector FIFO overrun: lines were lost
    INTERNAL = 0x7F

    @classmethod
    def name_of(cls, code: int) -> str:
        try:
            return cls(code).name
        except ValueError:
            return f"0x{code:02X}"


#: What the operator should do for each device error code.
ERROR_HINTS: dict[int, str] = {
    ErrorCode.BAD_FRAME: "check the cable and baud rate; the scanner saw corrupted bytes",
    ErrorCode.BAD_COMMAND: "driver and firmware disagree on the protocol; check versions",
    ErrorCode.CONFIG_RANGE: "request at most the lines and points the scanner reports in INFO",
    ErrorCode.NOT_CONFIGURED: "call configure() before scan()",
    ErrorCode.BUSY: "wait for the running scan to finish or call stop()",
    ErrorCode.LASER_FAULT: "check the laser interlock and power, then reconnect",
    ErrorCode.MIRROR_FAULT: "check the polygon mirror motor, then reconnect and rescan",
    ErrorCode.DETECTOR_OVERRUN: "lower the points per line or the exposure and rescan",
}


# --------------------------------------------------------------------------- messages


@dataclass(frozen=True, slots=True)
class GetInfo:
    """Host asks for the scanner's capabilities (answered by ``Info``)."""

    type = MsgType.GET_INFO


@dataclass(frozen=True, slots=True)
class Info:
    """Scanner capabilities: detector bins J×K, line limits, ADC depth, angle range."""

    bins_j: int
    bins_k: int
    bit_depth: int
    max_points: int
    max_lines: int
    max_angle_deg: float
    serial: str

    type = MsgType.INFO


@dataclass(frozen=True, slots=True)
class Configure:
    """Host sets the next scan: ``lines`` M, ``points`` N per line, exposure, PSD trigger."""

    lines: int
    points: int
    exposure_us: float
    psd: bool

    type = MsgType.CONFIGURE


@dataclass(frozen=True, slots=True)
class Start:
    """Host starts the configured scan: laser on, then LINE frames, then DONE."""

    type = MsgType.START


@dataclass(frozen=True, slots=True)
class Stop:
    """Host aborts any scan and turns the laser off (always acknowledged)."""

    type = MsgType.STOP


@dataclass(frozen=True, slots=True)
class Ack:
    """Scanner acknowledges the host frame of type ``of_type`` and sequence ``of_seq``."""

    of_type: int
    of_seq: int

    type = MsgType.ACK


@dataclass(frozen=True, slots=True)
class Line:
    """One scan line: ``index`` and N×J×K uint16 little-endian detector values.

    ``data`` is the raw little-endian payload after the index (2·N·J·K bytes);
    ``values()`` gives it as a uint16 array without copying.
    """

    index: int
    data: bytes

    type = MsgType.LINE

    def values(self) -> np.ndarray:
        """Detector values as a flat uint16 array of length N·J·K (read-only view)."""
        return np.frombuffer(self.data, dtype="<u2")


@dataclass(frozen=True, slots=True)
class Done:
    """Scanner finished a scan after sending ``lines`` LINE frames; laser is off."""

    lines: int

    type = MsgType.DONE


@dataclass(frozen=True, slots=True)
class Error:
    """Scanner reports a fault; a scan in progress is aborted and the laser is off."""

    code: int
    message: str

    type = MsgType.ERROR


Message = GetInfo | Info | Configure | Start | Stop | Ack | Line | Done | Error

_INFO = struct.Struct("<BBBBIIf")
_CONFIGURE = struct.Struct("<IIfB")
_ACK = struct.Struct("<BH")
_U32 = struct.Struct("<I")
_ERROR = struct.Struct("<H")
_MAX_TEXT = 255


# --------------------------------------------------------------------------- encoding


def _text(value: str, what: str) -> bytes:
    raw = value.encode("utf-8")
    if len(raw) > _MAX_TEXT:
        raise ValueError(f"{what} is {len(raw)} bytes of UTF-8; the protocol allows {_MAX_TEXT}")
    return bytes([len(raw)]) + raw


def _payload(msg: Message) -> bytes:
    if isinstance(msg, GetInfo | Start | Stop):
        return b""
    if isinstance(msg, Info):
        return (
            _INFO.pack(
                msg.bins_j, msg.bins_k, msg.bit_depth, 0, msg.max_points, msg.max_lines,
                msg.max_angle_deg,
            )
            + _text(msg.serial, "serial number")
        )
    if isinstance(msg, Configure):
        return _CONFIGURE.pack(msg.lines, msg.points, msg.exposure_us, 1 if msg.psd else 0)
    if isinstance(msg, Ack):
        return _ACK.pack(msg.of_type, msg.of_seq)
    if isinstance(msg, Line):
        return _U32.pack(msg.index) + msg.data
    if isinstance(msg, Done):
        return _U32.pack(msg.lines)
    if isinstance(msg, Error):
        return _ERROR.pack(msg.code) + _text(msg.message, "error message")
    raise TypeError(f"not a scanner message: {msg!r}")


def _frame(msg_type: int, seq: int, payload: bytes | bytearray) -> bytes:
    if not 0 <= seq <= 0xFFFF:
        raise ValueError(f"sequence number {seq} outside 0..65535")
    head = _HEADER.pack(SYNC, VERSION, msg_type, seq, 0, len(payload))
    return b"".join(
        (
            head,
            _U32.pack(zlib.crc32(head)),
            payload,
            _U32.pack(zlib.crc32(payload)),
        )
    )


def encode(msg: Message, seq: int) -> bytes:
    """Encode one message as a complete frame with sequence number ``seq`` (0..65535)."""
    return _frame(msg.type, seq, _payload(msg))


def encode_line(index: int, values: np.ndarray, seq: int) -> bytes:
    """Encode a LINE frame straight from a uint16 array of N·J·K values (any shape)."""
    data = np.ascontiguousarray(values, dtype="<u2").reshape(-1)
    payload = bytearray(4 + data.nbytes)
    _U32.pack_into(payload, 0, index)
    payload[4:] = data.view(np.uint8).data  # the little-endian bytes, no copy
    return _frame(MsgType.LINE, seq, payload)


# --------------------------------------------------------------------------- decoding


_LINK_HINT = "the link is corrupting bytes; check the cable"


def _bad(message: str, hint: str = _LINK_HINT) -> ProtocolError:
    return ProtocolError(message, device=_DEVICE, hint=hint)


def _read_text(payload: bytes, offset: int, what: str) -> str:
    if offset >= len(payload):
        raise _bad(f"{what} is missing from the frame")
    n = payload[offset]
    raw = payload[offset + 1 : offset + 1 + n]
    if len(raw) != n or offset + 1 + n != len(payload):
        rest = len(payload) - offset - 1
        raise _bad(f"{what} length {n} does not match the frame's {rest} bytes")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _bad(f"{what} is not valid UTF-8") from exc


def _expect_size(payload: bytes, size: int, name: str) -> None:
    if len(payload) != size:
        raise _bad(f"{name} payload is {len(payload)} bytes, expected {size}")


def decode_payload(msg_type: int, payload: bytes) -> Message:
    """Turn a frame's type and CRC-checked payload into a message (``ProtocolError`` if bad)."""
    if msg_type == MsgType.LINE:
        if len(payload) < 4 or (len(payload) - 4) % 2:
            raise _bad(f"LINE payload of {len(payload)} bytes is not an index plus uint16 values")
        return Line(_U32.unpack_from(payload)[0], payload[4:])
    if msg_type in (MsgType.GET_INFO, MsgType.START, MsgType.STOP):
        _expect_size(payload, 0, MsgType(msg_type).name)
        empty: dict[MsgType, type[GetInfo | Start | Stop]] = {
            MsgType.GET_INFO: GetInfo, MsgType.START: Start, MsgType.STOP: Stop}
        return empty[MsgType(msg_type)]()
    if msg_type == MsgType.INFO:
        if len(payload) < _INFO.size + 1:
            raise _bad(f"INFO payload of {len(payload)} bytes is too short")
        j, k, bits, _reserved, max_points, max_lines, angle = _INFO.unpack_from(payload)
        serial = _read_text(payload, _INFO.size, "INFO serial number")
        return Info(j, k, bits, max_points, max_lines, float(angle), serial)
    if msg_type == MsgType.CONFIGURE:
        _expect_size(payload, _CONFIGURE.size, "CONFIGURE")
        lines, points, exposure, flags = _CONFIGURE.unpack(payload)
        return Configure(lines, points, float(exposure), bool(flags & 1))
    if msg_type == MsgType.ACK:
        _expect_size(payload, _ACK.size, "ACK")
        return Ack(*_ACK.unpack(payload))
    if msg_type == MsgType.DONE:
        _expect_size(payload, _U32.size, "DONE")
        return Done(_U32.unpack(payload)[0])
    if msg_type == MsgType.ERROR:
        if len(payload) < _ERROR.size + 1:
            raise _bad(f"ERROR payload of {len(payload)} bytes is too short")
        (code,) = _ERROR.unpack_from(payload)
        return Error(code, _read_text(payload, _ERROR.size, "ERROR message"))
    raise _bad(f"unknown frame type 0x{msg_type:02X}", "driver and firmware disagree on protocol")


@dataclass(frozen=True, slots=True)
class Frame:
    """A decoded frame: its sequence number and message."""

    seq: int
    message: Message


class FrameDecoder:
    """Stream decoder: ``feed(bytes)`` returns the complete frames found so far.

    Bytes that do not start a valid header (line noise, a partial frame after a
    reconnect) are skipped and counted in ``skipped_bytes``: the decoder looks
    for the next sync word whose header CRC checks. A frame whose header is
    valid but whose payload CRC, length or content is wrong is dropped and
    reported by raising ``ProtocolError`` from ``feed``; the exception's
    ``frames`` attribute holds the good frames decoded before it in that call,
    and the bytes after the bad frame stay buffered, so ``feed(b"")`` carries on
    decoding. The buffer never holds more than one maximal frame plus the
    latest chunk.

    Parameters
    ----------
    max_payload : int
        Largest payload accepted; a header claiming more is a ``ProtocolError``.
    """

    def __init__(self, *, max_payload: int = DEFAULT_MAX_PAYLOAD) -> None:
        if max_payload < 16:
            raise ValueError(f"max_payload {max_payload} is too small for any frame")
        self.max_payload = max_payload
        self._buf = bytearray()
        self.skipped_bytes = 0
        self.frames_decoded = 0
        self.frames_rejected = 0

    def reset(self) -> None:
        """Drop buffered bytes (after a reconnect)."""
        self._buf.clear()

    @property
    def buffered(self) -> int:
        """Bytes waiting for the rest of their frame."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        """Add ``data`` and return every frame completed by it, in order."""
        buf = self._buf
        buf += data
        out: list[Frame] = []
        pos = 0
        try:
            while True:
                start = buf.find(SYNC, pos)
                if start < 0:
                    # Keep a trailing first sync byte: the sync word may straddle chunks.
                    keep = 1 if buf[-1:] == SYNC[:1] else 0
                    self.skipped_bytes += len(buf) - pos - keep
                    pos = len(buf) - keep
                    break
                self.skipped_bytes += start - pos
                pos = start
                if len(buf) - pos < HEADER_SIZE:
                    break
                head = bytes(buf[pos : pos + _HEADER.size])
                (header_crc,) = _U32.unpack_from(buf, pos + _HEADER.size)
                if zlib.crc32(head) != header_crc:
                    # A sync word inside data or noise, not a frame start.
                    self.skipped_bytes += 1
                    pos += 1
                    continue
                _sync, version, msg_type, seq, _flags, length = _HEADER.unpack(head)
                if version != VERSION:
                    pos += HEADER_SIZE
                    self.frames_rejected += 1
                    raise _bad(
                        f"frame version {version}, this driver speaks version {VERSION}",
                        "update the driver or the scanner firmware so they match",
                    )
                if length > self.max_payload:
                    pos += HEADER_SIZE
                    self.frames_rejected += 1
                    raise _bad(
                        f"frame length {length} exceeds the limit of {self.max_payload} bytes",
                        "the scanner sent an impossible length; reconnect it",
                    )
                end = pos + HEADER_SIZE + length + TRAILER_SIZE
                if len(buf) < end:
                    break
                p0, p1 = pos + HEADER_SIZE, end - TRAILER_SIZE
                (crc,) = _U32.unpack_from(buf, p1)
                pos = end
                # One copy per frame: CRC over a view, LINE data sliced straight out.
                with memoryview(buf) as mv:
                    good = zlib.crc32(mv[p0:p1]) == crc
                    is_line = msg_type == MsgType.LINE and length >= 4 and length % 2 == 0
                    if good and is_line:
                        index = _U32.unpack_from(buf, p0)[0]
                        message: Message = Line(index, bytes(mv[p0 + 4 : p1]))
                    elif good:
                        payload = bytes(mv[p0:p1])
                if not good:
                    self.frames_rejected += 1
                    raise _bad(
                        f"CRC mismatch in {_type_name(msg_type)} frame seq {seq} "
                        f"({length}-byte payload)"
                    )
                if not is_line:
                    try:
                        message = decode_payload(msg_type, payload)
                    except ProtocolError:
                        self.frames_rejected += 1
                        raise
                out.append(Frame(seq, message))
                self.frames_decoded += 1
        except ProtocolError as exc:
            exc.frames = out  # type: ignore[attr-defined]
            raise
        finally:
            del buf[:pos]
        return out


def _type_name(msg_type: int) -> str:
    try:
        return MsgType(msg_type).name
    except ValueError:
        return f"0x{msg_type:02X}"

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

Protocol version 2 adds the PSD means to the LINE stream (the PSD is sampled by
the scanner's DAQ clock, so each line's means arrive with its counts) and lets
the host switch the counts off when it only wants the means. Version 1 frames
are still encoded and decoded unchanged: the header's version byte says which
LINE layout a frame has, and INFO's byte 3 (reserved, 0, in version 1) says
which version the scanner speaks, so a version-2 host talks version 1 to a
version-1 scanner.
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
    "VERSIONS",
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
#: Highest protocol version this codec speaks; it decodes every one of ``VERSIONS``.
VERSION = 2
VERSIONS = (1, 2)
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
    #: Highest protocol version the scanner speaks (INFO byte 3, low nibble; 0 = 1).
    protocol: int = 1
    #: The scanner's DAQ samples a PSD and can put its means in LINE frames (byte 3, bit 4).
    psd_stream: bool = False

    type = MsgType.INFO


@dataclass(frozen=True, slots=True)
class Configure:
    """Host sets the next scan: ``lines`` M, ``points`` N per line, exposure, PSD trigger.

    Version 2 adds ``psd_stream`` (flag bit 1: each LINE carries the PSD's means)
    and ``counts`` (flag bit 2 *cleared* means counts on; set: LINE frames carry
    no detector counts).
    """

    lines: int
    points: int
    exposure_us: float
    psd: bool
    psd_stream: bool = False
    counts: bool = True

    type = MsgType.CONFIGURE

    @property
    def flags(self) -> int:
        return (1 if self.psd else 0) | (2 if self.psd_stream else 0) | (0 if self.counts else 4)

    @property
    def min_version(self) -> int:
        """Lowest protocol version that can carry this configuration."""
        return 2 if (self.psd_stream or not self.counts) else 1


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
    """One scan line: ``index``, N×J×K uint16 detector values and (version 2) PSD means.

    ``data`` is the raw little-endian counts (2·N·J·K bytes, empty when the
    counts are off); ``psd`` the raw little-endian PSD means, P × (f32 w_x,
    f32 w_y), empty when the line carries none. ``values()`` and
    ``psd_values()`` view them as arrays without copying. ``version`` is the
    frame's protocol version (a version-1 LINE has no PSD field).
    """

    index: int
    data: bytes
    psd: bytes = b""
    version: int = 1

    type = MsgType.LINE

    def values(self) -> np.ndarray:
        """Detector values as a flat uint16 array of length N·J·K (read-only view)."""
        return np.frombuffer(self.data, dtype="<u2")

    def psd_values(self) -> np.ndarray:
        """PSD means as a float32 array of shape (P, 2), x then y tangent (read-only view)."""
        return np.frombuffer(self.psd, dtype="<f4").reshape(-1, 2)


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
_LINE2 = struct.Struct("<II")  # version-2 LINE: index m, PSD points P
_ERROR = struct.Struct("<H")
_MAX_TEXT = 255


# --------------------------------------------------------------------------- encoding


def _text(value: str, what: str) -> bytes:
    raw = value.encode("utf-8")
    if len(raw) > _MAX_TEXT:
        raise ValueError(f"{what} is {len(raw)} bytes of UTF-8; the protocol allows {_MAX_TEXT}")
    return bytes([len(raw)]) + raw


def _payload(msg: Message, version: int = 1) -> bytes:
    if isinstance(msg, GetInfo | Start | Stop):
        return b""
    if isinstance(msg, Info):
        if not 1 <= msg.protocol <= 15:
            raise ValueError(f"INFO protocol version {msg.protocol} outside 1..15")
        features = (msg.protocol if msg.protocol > 1 else 0) | (0x10 if msg.psd_stream else 0)
        return (
            _INFO.pack(
                msg.bins_j, msg.bins_k, msg.bit_depth, features, msg.max_points, msg.max_lines,
                msg.max_angle_deg,
            )
            + _text(msg.serial, "serial number")
        )
    if isinstance(msg, Configure):
        if msg.min_version > version:
            raise ValueError("CONFIGURE with psd_stream or counts off needs protocol version 2")
        return _CONFIGURE.pack(msg.lines, msg.points, msg.exposure_us, msg.flags)
    if isinstance(msg, Ack):
        return _ACK.pack(msg.of_type, msg.of_seq)
    if isinstance(msg, Line):
        if version == 1:
            if msg.psd:
                raise ValueError("a version-1 LINE cannot carry PSD means")
            return _U32.pack(msg.index) + msg.data
        if len(msg.psd) % 8 or len(msg.data) % 2:
            raise ValueError("LINE counts must be whole u16 and PSD means whole (f32, f32) pairs")
        return _LINE2.pack(msg.index, len(msg.psd) // 8) + msg.data + msg.psd
    if isinstance(msg, Done):
        return _U32.pack(msg.lines)
    if isinstance(msg, Error):
        return _ERROR.pack(msg.code) + _text(msg.message, "error message")
    raise TypeError(f"not a scanner message: {msg!r}")


def _check_version(version: int) -> None:
    if version not in VERSIONS:
        raise ValueError(f"protocol version {version} not one of {VERSIONS}")


def _frame(msg_type: int, seq: int, payload: bytes | bytearray, version: int = 1) -> bytes:
    if not 0 <= seq <= 0xFFFF:
        raise ValueError(f"sequence number {seq} outside 0..65535")
    _check_version(version)
    head = _HEADER.pack(SYNC, version, msg_type, seq, 0, len(payload))
    return b"".join(
        (
            head,
            _U32.pack(zlib.crc32(head)),
            payload,
            _U32.pack(zlib.crc32(payload)),
        )
    )


def encode(msg: Message, seq: int, version: int = 1) -> bytes:
    """Encode one message as a complete frame with sequence number ``seq`` (0..65535).

    ``version`` is the frame's protocol version (1 or 2); only LINE frames differ
    between them, and CONFIGURE's version-2 flags need a version-2 frame.
    """
    _check_version(version)
    return _frame(msg.type, seq, _payload(msg, version), version)


def encode_line(
    index: int,
    values: np.ndarray,
    seq: int,
    *,
    psd: np.ndarray | None = None,
    version: int | None = None,
) -> bytes:
    """Encode a LINE frame straight from a uint16 array of N·J·K values (any shape).

    ``psd`` (float32 (P, 2), x then y tangent) adds the PSD means; that, or
    ``version=2``, makes a version-2 frame (index, P, counts, means). ``values``
    may be empty (counts off, version 2 only).
    """
    data = np.ascontiguousarray(values, dtype="<u2").reshape(-1)
    if version is None:
        version = 1 if psd is None else 2
    _check_version(version)
    if version == 1:
        if psd is not None:
            raise ValueError("a version-1 LINE cannot carry PSD means")
        payload = bytearray(4 + data.nbytes)
        _U32.pack_into(payload, 0, index)
        payload[4:] = data.view(np.uint8).data  # the little-endian bytes, no copy
        return _frame(MsgType.LINE, seq, payload, 1)
    means = (np.empty((0, 2), "<f4") if psd is None
             else np.ascontiguousarray(psd, dtype="<f4"))
    if means.ndim != 2 or means.shape[1] != 2:
        raise ValueError(f"psd must have shape (P, 2), got {means.shape}")
    payload = bytearray(_LINE2.size + data.nbytes + means.nbytes)
    _LINE2.pack_into(payload, 0, index, means.shape[0])
    end = _LINE2.size + data.nbytes
    payload[_LINE2.size:end] = data.view(np.uint8).data
    payload[end:] = means.reshape(-1).view(np.uint8).data
    return _frame(MsgType.LINE, seq, payload, 2)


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


def _decode_line(payload: bytes | memoryview, version: int) -> Line:
    size = len(payload)
    if version == 1:
        if size < 4 or (size - 4) % 2:
            raise _bad(f"LINE payload of {size} bytes is not an index plus uint16 values")
        return Line(_U32.unpack_from(payload)[0], bytes(payload[4:]))
    if size < _LINE2.size:
        raise _bad(f"version-2 LINE payload of {size} bytes has no index and PSD count")
    index, n_psd = _LINE2.unpack_from(payload)
    counts = size - _LINE2.size - 8 * n_psd
    if counts < 0 or counts % 2:
        raise _bad(f"LINE {index}: a PSD field of {n_psd} points does not fit its {size}-byte "
                   "payload of counts and means")
    end = _LINE2.size + counts
    return Line(index, bytes(payload[_LINE2.size:end]), bytes(payload[end:]), 2)


def decode_payload(msg_type: int, payload: bytes, version: int = 1) -> Message:
    """Turn a frame's type and CRC-checked payload into a message (``ProtocolError`` if bad).

    ``version`` is the frame's protocol version (it selects the LINE layout).
    """
    if msg_type == MsgType.LINE:
        return _decode_line(payload, version)
    if msg_type in (MsgType.GET_INFO, MsgType.START, MsgType.STOP):
        _expect_size(payload, 0, MsgType(msg_type).name)
        empty: dict[MsgType, type[GetInfo | Start | Stop]] = {
            MsgType.GET_INFO: GetInfo, MsgType.START: Start, MsgType.STOP: Stop}
        return empty[MsgType(msg_type)]()
    if msg_type == MsgType.INFO:
        if len(payload) < _INFO.size + 1:
            raise _bad(f"INFO payload of {len(payload)} bytes is too short")
        j, k, bits, features, max_points, max_lines, angle = _INFO.unpack_from(payload)
        serial = _read_text(payload, _INFO.size, "INFO serial number")
        return Info(j, k, bits, max_points, max_lines, float(angle), serial,
                    protocol=max(1, features & 0x0F), psd_stream=bool(features & 0x10))
    if msg_type == MsgType.CONFIGURE:
        _expect_size(payload, _CONFIGURE.size, "CONFIGURE")
        lines, points, exposure, flags = _CONFIGURE.unpack(payload)
        allowed = 0x01 if version == 1 else 0x07
        if flags & ~allowed:
            raise _bad(f"CONFIGURE flags 0x{flags:02X} undefined in protocol version {version}",
                       "driver and firmware disagree on the protocol; check versions")
        return Configure(lines, points, float(exposure), bool(flags & 1),
                         psd_stream=bool(flags & 2), counts=not flags & 4)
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
    version: int = 1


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
                if version not in VERSIONS:
                    pos += HEADER_SIZE
                    self.frames_rejected += 1
                    raise _bad(
                        f"frame version {version}, this driver speaks versions "
                        f"{', '.join(map(str, VERSIONS))}",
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
                    if good and is_line and version == 1:
                        index = _U32.unpack_from(buf, p0)[0]
                        message: Message = Line(index, bytes(mv[p0 + 4 : p1]))
                    elif good and msg_type == MsgType.LINE and version == 2:
                        is_line = True
                        line_error: str | None = None
                        with mv[p0:p1] as body:
                            try:
                                message = _decode_line(body, 2)
                            except ProtocolError as exc:
                                line_error = exc.message
                        if line_error is not None:
                            # Raised outside the views, so the buffer can be trimmed.
                            self.frames_rejected += 1
                            raise _bad(line_error)
                    elif good:
                        is_line = False
                        payload = bytes(mv[p0:p1])
                if not good:
                    self.frames_rejected += 1
                    raise _bad(
                        f"CRC mismatch in {_type_name(msg_type)} frame seq {seq} "
                        f"({length}-byte payload)"
                    )
                if not is_line:
                    try:
                        message = decode_payload(msg_type, payload, version)
                    except ProtocolError:
                        self.frames_rejected += 1
                        raise
                out.append(Frame(seq, message, version))
                self.frames_decoded += 1
        except ProtocolError as exc:
            exc.frames = out
            raise
        finally:
            del buf[:pos]
        return out


def _type_name(msg_type: int) -> str:
    try:
        return MsgType(msg_type).name
    except ValueError:
        return f"0x{msg_type:02X}"

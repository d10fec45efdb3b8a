"""Sans-IO codec of the LED light controller's ASCII protocol (``PROTOCOL.md``).

Bytes in, messages out, no sockets: both the driver and the simulated
controller use it, and tests feed it literal and fuzzed byte strings. Every
malformed line raises :class:`~drivers.errors.ProtocolError` and nothing
else; the line decoder then resumes at the next line, so one corrupted reply
never desynchronises the stream.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import Generic, TypeVar

from drivers.errors import ProtocolError
from drivers.link import collect

__all__ = [
    "COMMANDS",
    "MAX_CHANNELS",
    "MAX_LINE",
    "ErrorCode",
    "LineDecoder",
    "Reply",
    "Request",
    "checksum",
    "decode_reply",
    "decode_request",
    "encode_reply",
    "encode_request",
    "format_mask",
    "parse_mask",
]

MAX_LINE = 128  # bytes per line, terminator included
MAX_SEQ = 9999
MAX_CHANNELS = 32
#: Commands and their argument counts.
COMMANDS = {"ID": 0, "SI": 2, "SP": 3, "EN": 1, "TR": 1, "AO": 0, "ST": 0, "CF": 0}

_TOKEN = re.compile(r"^[\x21-\x29\x2b-\x7e]+$")  # printable ASCII without space and '*'


class ErrorCode(IntEnum):
    BAD_FRAME = 1
    UNKNOWN_COMMAND = 2
    BAD_ARGUMENT = 3
    OUT_OF_RANGE = 4
    CHANNEL_FAULT = 20
    FAULT_LATCHED = 21
    OVER_TEMPERATURE = 22


@dataclass(frozen=True)
class Request:
    seq: int
    command: str
    args: tuple[str, ...] = ()


@dataclass(frozen=True)
class Reply:
    """``ok`` replies carry ``fields``; errors carry ``code`` and ``text``."""

    seq: int
    ok: bool
    fields: tuple[str, ...] = ()
    code: int = 0
    text: str = ""


def checksum(body: bytes) -> int:
    """XOR of every byte (NMEA 0183 style)."""
    ck = 0
    for b in body:
        ck ^= b
    return ck


def _frame(body: str) -> bytes:
    raw = body.encode("ascii")
    line = raw + b"*" + f"{checksum(raw):02X}".encode() + b"\r\n"
    if len(line) > MAX_LINE:
        raise ValueError(f"line of {len(line)} bytes exceeds {MAX_LINE}")
    return line


def _check_seq(seq: int) -> None:
    if not 0 <= int(seq) <= MAX_SEQ:
        raise ValueError(f"seq must be 0..{MAX_SEQ}, got {seq}")


def _check_tokens(tokens, what: str) -> None:
    for t in tokens:
        if not _TOKEN.match(t):
            raise ValueError(f"{what} {t!r} must be printable ASCII without spaces or '*'")


def encode_request(seq: int, command: str, *args: object) -> bytes:
    """One request line; ``ValueError`` for an unknown command or wrong argument count."""
    _check_seq(seq)
    if command not in COMMANDS:
        raise ValueError(f"unknown command {command!r}; known: {sorted(COMMANDS)}")
    sargs = tuple(str(a) for a in args)
    if len(sargs) != COMMANDS[command]:
        raise ValueError(f"{command} takes {COMMANDS[command]} argument(s), got {len(sargs)}")
    _check_tokens(sargs, "argument")
    return _frame(" ".join((str(int(seq)), command, *sargs)))


def encode_reply(reply: Reply) -> bytes:
    _check_seq(reply.seq)
    if reply.ok:
        _check_tokens(reply.fields, "field")
        return _frame(" ".join((str(reply.seq), "OK", *reply.fields)))
    text = reply.text.replace("*", "x")
    text = "".join(ch if 0x20 <= ord(ch) < 0x7F else "?" for ch in text)
    head = f"{reply.seq} ER {int(reply.code)} "
    return _frame(head + text[: MAX_LINE - len(head) - 6])


def _unframe(line: bytes) -> list[str]:
    """Check length, characters and checksum of one line (terminator stripped)."""
    if len(line) + 2 > MAX_LINE:
        raise ProtocolError(f"line of {len(line) + 2} bytes exceeds {MAX_LINE}", device="light")
    if any(b < 0x20 or b > 0x7E for b in line):
        raise ProtocolError("line contains non-printable bytes", device="light")
    star = line.rfind(b"*")
    if star < 0 or len(line) - star != 3:
        raise ProtocolError(f"line {line[:40]!r} has no '*CK' checksum", device="light")
    body, ck = line[:star], line[star + 1 :]
    # PROTOCOL.md: two upper-case hex digits; int(ck, 16) alone would also take "e3",
    # " 3" or "+3", so a flipped case bit could go unnoticed.
    if re.fullmatch(rb"[0-9A-F]{2}", ck) is None:
        raise ProtocolError(f"checksum {ck!r} is not hex (two upper-case digits)",
                            device="light")
    want = int(ck, 16)
    if checksum(body) != want:
        raise ProtocolError(
            f"checksum mismatch in {body[:40]!r}: {ck.decode()} != {checksum(body):02X}",
            device="light",
        )
    parts = body.decode("ascii").split(" ")
    if len(parts) < 2 or not parts[0].isdigit() or int(parts[0]) > MAX_SEQ:
        raise ProtocolError(f"line {body[:40]!r} does not start with a sequence number",
                            device="light")
    return parts


def decode_request(line: bytes) -> Request:
    """Parse one request line (terminator stripped). ProtocolError if malformed."""
    parts = _unframe(line)
    return Request(int(parts[0]), parts[1], tuple(p for p in parts[2:]))


def decode_reply(line: bytes) -> Reply:
    """Parse one reply line (terminator stripped). ProtocolError if malformed."""
    parts = _unframe(line)
    seq, kind = int(parts[0]), parts[1]
    if kind == "OK":
        if any(p == "" for p in parts[2:]):
            raise ProtocolError("empty field in OK reply", device="light")
        return Reply(seq, True, tuple(parts[2:]))
    if kind == "ER":
        if len(parts) < 3 or not parts[2].isdigit():
            raise ProtocolError(f"ER reply without a numeric code: {line[:40]!r}", device="light")
        return Reply(seq, False, code=int(parts[2]), text=" ".join(parts[3:]))
    raise ProtocolError(f"reply kind {kind[:8]!r} is neither OK nor ER", device="light")


T = TypeVar("T")


class LineDecoder(Generic[T]):
    """Split a byte stream into CRLF lines (LF alone accepted), bounded in length,
    and parse each: a :class:`drivers.link.FrameCodec`.

    ``feed(bytes)`` returns ``parse(line)`` for every line completed so far
    (``LineDecoder(decode_reply)`` in the client, ``LineDecoder(decode_request)``
    in the controller, ``LineDecoder(bytes)`` for the raw lines). A line that
    grows past ``MAX_LINE`` without a terminator is dropped up to the next
    terminator and reported once as ProtocolError, as is a line ``parse``
    refuses; the good lines before it are in the error's ``frames`` and
    ``feed(b"")`` carries on with the rest.
    """

    def __init__(self, parse: Callable[[bytes], T]) -> None:
        self._parse = parse
        self._buf = bytearray()
        self._discarding = False

    def feed(self, data: bytes) -> list[T]:
        self._buf += data
        return collect(self._next)

    def _next(self) -> T | None:
        line = self._next_line()
        return None if line is None else self._parse(line)

    def _next_line(self) -> bytes | None:
        while True:
            nl = self._buf.find(b"\n")
            if nl < 0:
                if len(self._buf) > MAX_LINE:
                    del self._buf[:]
                    if not self._discarding:
                        self._discarding = True
                        raise ProtocolError(f"line longer than {MAX_LINE} bytes", device="light")
                return None
            line = bytes(self._buf[:nl])
            del self._buf[: nl + 1]
            if self._discarding:
                self._discarding = False
                continue
            if line.endswith(b"\r"):
                line = line[:-1]
            if len(line) + 2 > MAX_LINE:
                raise ProtocolError(f"line longer than {MAX_LINE} bytes", device="light")
            return line


def format_mask(channels, n_channels: int) -> str:
    """Channel numbers (1-based) -> hex mask; ValueError outside 1..n_channels."""
    mask = 0
    for ch in channels:
        ch = int(ch)
        if not 1 <= ch <= n_channels:
            raise ValueError(f"channel {ch} outside 1..{n_channels}")
        mask |= 1 << (ch - 1)
    return f"{mask:05X}"


def parse_mask(text: str, n_channels: int = MAX_CHANNELS) -> frozenset[int]:
    """Hex mask -> set of channel numbers; ProtocolError if not hex or beyond ``n_channels``."""
    if not 1 <= len(text) <= 8:
        raise ProtocolError(f"mask {text[:12]!r} must have 1..8 hex digits", device="light")
    try:
        mask = int(text, 16)
    except ValueError:
        raise ProtocolError(f"mask {text[:12]!r} is not hexadecimal", device="light") from None
    chans = frozenset(i + 1 for i in range(32) if mask >> i & 1)
    if chans and max(chans) > n_channels:
        raise ProtocolError(f"mask {text} names channel {max(chans)} > {n_channels}",
                            device="light")
    return chans

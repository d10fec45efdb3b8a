"""Register map and value conversions for the PSD (position sensitive detector).

Pure functions and constants only: which register holds what (documented in
``drivers/psd/REGISTERS.md``), how float32 values sit in pairs of 16-bit
registers in either word order, and how a register range is cut into Modbus
requests of at most 125 registers. The device module does the I/O through
pymodbus, the simulator serves the same map.

Design choice: Modbus addresses only 65 536 registers per table, far less than
a 1000×1397-point map needs (5.6 M registers), so the map is *paged by line*:
the host writes ``LINE_SELECT`` and then reads that line's X and Y float32
blocks. Each page starts with an echo of the selected line, read in the same
request as the first X chunk, so a page that does not match the request is
detected without an extra round trip.

Map version 3 mirrors that page in the holding registers at the same addresses,
so one FC 23 (read/write multiple registers) transaction selects a line *and*
reads part of its page: every read then carries its own selection, and a whole
map can be pipelined across lines with no ordering assumption about the server.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = [
    "DEVICE_ID",
    "HR",
    "IR",
    "MAP_VERSION",
    "MAX_REGS_PER_READ",
    "Status",
    "WordOrder",
    "chunks",
    "fixed_to_floats",
    "floats_to_fixed",
    "floats_to_registers",
    "max_points_for_map",
    "registers_to_floats",
    "x_base",
    "y_base",
]

WordOrder = Literal["big", "little"]

#: Modbus limit for FC 3/4 reads (253-byte PDU).
MAX_REGS_PER_READ = 125
DEVICE_ID = 0x5053  # "PS"
#: Register map version 2 adds the FORMAT holding register and FIXED_SHIFT (16-bit means);
#: version 3 mirrors the data page in the holding registers for FC 23 page reads.
MAP_VERSION = 3
MAP_VERSIONS = (1, 2, 3)
#: Map version from which ``read_write_page`` (FC 23) reads a page.
FC23_MAP_VERSION = 3
#: Modbus function 23, read/write multiple registers: the write happens before the read.
FC_READ_WRITE = 23
#: Data formats (``HR.FORMAT``): float32 pairs, or one int16 fixed-point register per value.
FORMAT_FLOAT32 = 0
FORMAT_FIXED16 = 1
#: int16 value marking a mean outside the fixed-point range (saturated or invalid).
FIXED_INVALID = -32768


class HR:
    """Holding registers (read/write, FC 3/6/16): configuration."""

    LINES = 0  # lines M of the armed acquisition
    POINTS = 1  # points N per line
    CONTROL = 2  # 0 = idle (disarm), 1 = arm
    LINE_SELECT = 3  # line whose X/Y blocks the input-register page shows
    FORMAT = 4  # map version 2: 0 float32 (two registers a value), 1 int16 fixed point
    COUNT = 5  # writable registers (map version 2 and later)
    #: map version 3: holding registers PAGE_LINE … mirror the input-register page (read-only)
    PAGE = 16


class IR:
    """Input registers (read-only, FC 4): identity, status, line counter, data page."""

    DEVICE_ID = 0
    MAP_VERSION = 1
    STATUS = 2  # bit field, see Status
    LINES_DONE = 3  # line counter: lines acquired since ARM
    MAX_LINES = 4
    MAX_POINTS = 5
    FAULT_CODE = 6  # device fault code when Status.FAULT is set, else 0
    FIXED_SHIFT = 7  # map version 2: fixed-point means are raw / 2**FIXED_SHIFT
    HEADER_COUNT = 8
    PAGE_LINE = 16  # echo of LINE_SELECT for the page now shown (0xFFFF: none)
    PAGE_POINTS = 17  # valid points in the page
    DATA = 32  # X block: float32 × MAX_POINTS; then Y block: float32 × MAX_POINTS


class Status:
    """Bits of ``IR.STATUS``."""

    ARMED = 1 << 0
    ACQUIRING = 1 << 1
    COMPLETE = 1 << 2
    FAULT = 1 << 3


def max_points_for_map() -> int:
    """Most points per line the 65 536-register input table can page (X and Y blocks)."""
    return (65536 - IR.DATA) // 4


def x_base() -> int:
    """First register of the X block."""
    return IR.DATA


def y_base(max_points: int, data_format: int = FORMAT_FLOAT32) -> int:
    """First register of the Y block for a device with ``max_points`` points per line."""
    return IR.DATA + (max_points if data_format == FORMAT_FIXED16 else 2 * max_points)


def registers_per_value(data_format: int) -> int:
    """Registers one mean takes: 2 (float32) or 1 (int16 fixed point)."""
    return 1 if data_format == FORMAT_FIXED16 else 2


def floats_to_fixed(values: np.ndarray, shift: int) -> np.ndarray:
    """float -> int16 fixed point ``round(v · 2**shift)`` as uint16 registers.

    Values outside the int16 range, and non-finite ones, become ``FIXED_INVALID``.
    """
    v = np.asarray(values, dtype=np.float64).reshape(-1) * float(1 << shift)
    raw = np.rint(np.nan_to_num(v, nan=np.inf))
    out = np.where(np.abs(raw) <= 32767, raw, FIXED_INVALID).astype(np.int16)
    return out.view(np.uint16)


def fixed_to_floats(registers: np.ndarray | list[int], shift: int) -> np.ndarray:
    """int16 fixed-point registers -> float32 ``raw / 2**shift`` (``FIXED_INVALID`` -> NaN)."""
    raw = np.asarray(registers, dtype=np.uint16).view(np.int16)
    out = raw.astype(np.float32) * np.float32(1.0 / (1 << shift))
    out[raw == FIXED_INVALID] = np.nan
    return out


@dataclass(frozen=True, slots=True)
class Chunk:
    address: int
    count: int


def chunks(start: int, count: int, limit: int = MAX_REGS_PER_READ - 1) -> list[Chunk]:
    """Cut ``count`` registers from ``start`` into reads of at most ``limit`` registers.

    The default limit is 124, not 125, so that a chunk starting on an even
    register never splits a float32 pair across two requests.
    """
    if not 1 <= limit <= MAX_REGS_PER_READ:
        raise ValueError(f"limit must be in 1..{MAX_REGS_PER_READ}, got {limit}")
    if count < 0 or start < 0 or start + count > 65536:
        raise ValueError(f"register range {start}+{count} outside 0..65535")
    return [Chunk(a, min(limit, start + count - a)) for a in range(start, start + count, limit)]


def registers_to_floats(registers: np.ndarray | list[int], word_order: WordOrder) -> np.ndarray:
    """Pairs of 16-bit registers -> float32. ``big``: high word first (Modbus convention)."""
    regs = np.asarray(registers, dtype=np.uint32)
    if regs.size % 2:
        raise ValueError(f"need an even number of registers for float32, got {regs.size}")
    pairs = regs.reshape(-1, 2)
    hi, lo = (pairs[:, 0], pairs[:, 1]) if word_order == "big" else (pairs[:, 1], pairs[:, 0])
    return ((hi << 16) | lo).astype(np.uint32).view(np.float32)


def floats_to_registers(values: np.ndarray, word_order: WordOrder) -> np.ndarray:
    """float32 -> uint16 registers, two per value, in the given word order."""
    bits = np.ascontiguousarray(values, dtype=np.float32).reshape(-1).view(np.uint32)
    hi = (bits >> 16).astype(np.uint16)
    lo = (bits & 0xFFFF).astype(np.uint16)
    first, second = (hi, lo) if word_order == "big" else (lo, hi)
    return np.stack([first, second], axis=1).reshape(-1)


def check_word_order(word_order: str) -> WordOrder:
    if word_order not in ("big", "little"):
        raise ValueError(f"word_order must be 'big' or 'little', got {word_order!r}")
    return word_order  # type: ignore[return-value]

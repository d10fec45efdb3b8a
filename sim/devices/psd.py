"""Simulated PSD: a pymodbus server serving the register map of ``drivers.psd``.

The server is pymodbus' own (``ModbusTcpServer``, or ``ModbusSerialServer``
with RTU framing on a pseudo-terminal pair), so the driver talks real Modbus.
The register contents come from an async ``SimDevice`` action that pymodbus
calls on every access: reads are filled from the current state (status, line
counter, the selected line's page of X/Y float32 values) and writes update it
(arm, line select), so a 1000×1397 map never has to live in pymodbus'
register lists at once.

Data arrive through ``load(means)``, normally from the scanner simulator's
``on_scan_start`` hook, with the render's PSD means (M, N, 2); arming clears
them, as a real acquisition would, so load after arming. Faults are
one-shot and counted in requests: a Modbus exception reply, a stall (no answer
for ``seconds``), or a disconnect (the server drops every connection).

Two Modbus TCP servers serve the same register logic: pymodbus' own
(``serve_tcp(server="pymodbus")``; one request per connection at a time,
≈ 0.2–1 ms of Python per request) and a small asyncio server
(``server="fast"``, the default) that answers pipelined requests — several
outstanding transaction ids on a connection — in order, as Modbus TCP allows
and a PSD's firmware would, at a few tens of µs per request. The driver's
pymodbus client talks to both (a cross-check of each against the other).
Map version 2: ``HR.FORMAT`` selects float32 means or int16 fixed point
(``raw / 2**fixed_shift``), half the registers. Map version 3 (the default)
mirrors the page in the holding registers, so FC 23 selects a line and reads
its page in one transaction (both servers answer it).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import struct
import tty
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymodbus.constants import ExcCodes
from pymodbus.framer import FramerType
from pymodbus.server import ModbusSerialServer, ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from drivers.psd import codec, mbtcp
from drivers.psd.codec import HR, IR, Status

__all__ = ["PSD_FAULT_KINDS", "PsdFault", "PsdFaults", "PsdSimulator"]

#: exception (a Modbus exception reply with ``code``), stall (no answer for
#: ``seconds``), disconnect (every connection dropped), device_fault (STATUS
#: fault bit set with FAULT_CODE ``code`` until the next arm).
PSD_FAULT_KINDS = ("exception", "stall", "disconnect", "device_fault")


@dataclass(frozen=True, slots=True)
class PsdFault:
    """A fault that fires on the request ``after`` requests from now."""

    kind: str
    after: int = 0
    code: int = ExcCodes.DEVICE_FAILURE
    seconds: float = 0.0


class PsdFaults:
    """One-shot faults keyed by request count."""

    def __init__(self) -> None:
        self._armed: list[tuple[int, PsdFault]] = []
        self.requests = 0
        self.fired: deque[PsdFault] = deque(maxlen=1000)  # the latest (bounded)

    def add(
        self,
        kind: str,
        *,
        after: int = 0,
        code: int = ExcCodes.DEVICE_FAILURE,
        seconds: float = 0.0,
    ) -> PsdFault:
        """Arm ``kind`` for the request ``after`` requests from now (0 = the next one)."""
        if kind not in PSD_FAULT_KINDS:
            raise ValueError(f"unknown PSD fault {kind!r}; known: {', '.join(PSD_FAULT_KINDS)}")
        if kind == "stall" and not seconds > 0:
            raise ValueError(f"a stall needs seconds > 0, got {seconds}")
        if after < 0:
            raise ValueError(f"after must be >= 0, got {after}")
        fault = PsdFault(kind, after, int(code), seconds)
        self._armed.append((self.requests + after, fault))
        return fault

    def clear(self) -> None:
        self._armed.clear()

    def take(self) -> list[PsdFault]:
        """Count one request and return the faults that fire on it."""
        n = self.requests
        self.requests += 1
        if not self._armed:
            return []
        hit = [f for at, f in self._armed if at == n]
        self._armed = [(at, f) for at, f in self._armed if at != n]
        self.fired.extend(hit)
        return hit


class PsdSimulator:
    """A PSD on 127.0.0.1 (Modbus TCP) or on a pty pair (Modbus RTU).

    Parameters
    ----------
    seed : int
        Seed for the measurement noise added at ``load``.
    unit : int
        Modbus unit id.
    word_order : {"big", "little"}
        How the device orders the two registers of a float32.
    max_lines, max_points : int
        Limits in the identity registers (``max_points`` ≤ 16376 by the map).
    noise_std : float
        Gaussian noise (in tangent units) added to the means at ``load``.
    line_rate_hz : float, optional
        If set, lines become available at this rate after ``load`` (the line
        counter runs like a real acquisition); otherwise all at once.
    """

    def __init__(
        self,
        *,
        seed: int,
        unit: int = 1,
        word_order: str = "big",
        max_lines: int = 4096,
        max_points: int = 4096,
        noise_std: float = 0.0,
        line_rate_hz: float | None = None,
        fixed_shift: int = 15,
        map_version: int = codec.MAP_VERSION,
    ) -> None:
        if not 1 <= max_points <= codec.max_points_for_map():
            raise ValueError(f"max_points must be in 1..{codec.max_points_for_map()}")
        self.seed = seed
        self.unit = unit
        self.word_order = codec.check_word_order(word_order)
        self.max_lines = max_lines
        self.max_points = max_points
        self.noise_std = noise_std
        self.line_rate_hz = line_rate_hz
        if not 0 <= fixed_shift <= 30:
            raise ValueError(f"fixed_shift must be in 0..30, got {fixed_shift}")
        if map_version not in codec.MAP_VERSIONS:
            raise ValueError(f"map_version must be one of {codec.MAP_VERSIONS}")
        self.fixed_shift = fixed_shift
        self.map_version = map_version
        self._fast_writers: set[asyncio.StreamWriter] = set()
        self.rng = np.random.default_rng(seed)
        self.faults = PsdFaults()
        self.hr = np.zeros(HR.COUNT, dtype=np.int64)
        self.means: np.ndarray | None = None
        self.loads = 0
        self.armed_events: deque[tuple[bool, int, int]] = deque(maxlen=1000)
        self.fault_code = 0
        self._loaded_at = 0.0
        self._page = np.zeros(IR.DATA + 4 * max_points, dtype=np.uint16)
        self._page_line = -1
        self._servers: list[Any] = []
        self._fast_servers: list[asyncio.AbstractServer] = []
        self._closing = asyncio.Event()
        self._inflight = 0
        self._idle = asyncio.Event()
        self._idle.set()
        self._bridge_tasks: list[asyncio.Task] = []
        self._fds: list[int] = []

    # ------------------------------------------------------------------ data

    def load(self, means: np.ndarray) -> None:
        """Make a measurement available: ``means`` float (M, N, 2), x then y tangent."""
        w = np.asarray(means, dtype=np.float32)
        if w.ndim != 3 or w.shape[2] != 2:
            raise ValueError(f"means must have shape (M, N, 2), got {w.shape}")
        if w.shape[0] > self.max_lines or w.shape[1] > self.max_points:
            raise ValueError(
                f"means of {w.shape[0]}x{w.shape[1]} exceed the PSD's "
                f"{self.max_lines}x{self.max_points}"
            )
        if self.noise_std > 0:
            w = (w + self.rng.normal(0.0, self.noise_std, size=w.shape)).astype(np.float32)
        self.means = w
        self.loads += 1
        self._loaded_at = asyncio.get_running_loop().time() if self._running_loop() else 0.0
        self._page_line = -1

    @staticmethod
    def _running_loop() -> bool:
        try:
            asyncio.get_running_loop()
        except RuntimeError:
            return False
        return True

    @property
    def armed(self) -> bool:
        return bool(self.hr[HR.CONTROL] == 1)

    def _lines_done(self) -> int:
        w = self.means
        if not self.armed or w is None:
            return 0
        if (w.shape[0], w.shape[1]) != (int(self.hr[HR.LINES]), int(self.hr[HR.POINTS])):
            return 0
        if self.line_rate_hz is None:
            return w.shape[0]
        elapsed = asyncio.get_running_loop().time() - self._loaded_at
        return int(min(w.shape[0], elapsed * self.line_rate_hz))

    def _header(self) -> list[int]:
        done = self._lines_done()
        total = int(self.hr[HR.LINES])
        bits = 0
        if self.armed:
            bits |= Status.ARMED
            bits |= Status.COMPLETE if total and done >= total else Status.ACQUIRING
        if self.fault_code:
            bits |= Status.FAULT
        return [
            codec.DEVICE_ID, self.map_version, bits, done, self.max_lines, self.max_points,
            self.fault_code, self.fixed_shift if self.map_version >= 2 else 0,
        ]

    def _fill_page(self, line: int) -> None:
        page = self._page
        page[:] = 0
        page[IR.PAGE_LINE] = 0xFFFF
        w = self.means
        if w is None or not 0 <= line < self._lines_done():
            self._page_line = -1
            return
        n = w.shape[1]
        page[IR.PAGE_LINE] = line
        page[IR.PAGE_POINTS] = n
        fmt = int(self.hr[HR.FORMAT])
        xb, yb = codec.x_base(), codec.y_base(self.max_points, fmt)
        if fmt == codec.FORMAT_FIXED16:
            page[xb : xb + n] = codec.floats_to_fixed(w[line, :, 0], self.fixed_shift)
            page[yb : yb + n] = codec.floats_to_fixed(w[line, :, 1], self.fixed_shift)
        else:
            page[xb : xb + 2 * n] = codec.floats_to_registers(w[line, :, 0], self.word_order)
            page[yb : yb + 2 * n] = codec.floats_to_registers(w[line, :, 1], self.word_order)
        self._page_line = line

    # ------------------------------------------------------------------ pymodbus hook

    async def _action(
        self,
        function_code: int,
        start_address: int,
        address: int,
        count: int,
        registers: list[int],
        set_values: list[int] | list[bool] | None,
    ) -> ExcCodes | None:
        self._inflight += 1
        self._idle.clear()
        try:
            for fault in self.faults.take():
                if fault.kind == "exception":
                    return ExcCodes(fault.code)
                if fault.kind == "stall":
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(self._closing.wait(), fault.seconds)
                if fault.kind == "disconnect":
                    asyncio.get_running_loop().call_soon(self.drop_connections)
                    return None
                if fault.kind == "device_fault":
                    self.fault_code = fault.code
            return self._serve(function_code, start_address, address, count, registers, set_values)
        finally:
            self._inflight -= 1
            if not self._inflight:
                self._idle.set()

    def _serve(
        self,
        fc: int,
        start: int,
        address: int,
        count: int,
        registers: list[int],
        values: list[int] | list[bool] | None,
    ) -> ExcCodes | None:
        off = address - start
        if fc == 4:
            if address < IR.HEADER_COUNT:
                registers[: IR.HEADER_COUNT] = self._header()
            if address + count > IR.PAGE_LINE:
                line = int(self.hr[HR.LINE_SELECT])
                if self._page_line != line:
                    self._fill_page(line)
                lo = max(address, IR.PAGE_LINE)
                registers[lo - start : off + count] = self._page[lo : address + count].tolist()
            return None
        if fc in (3, codec.FC_READ_WRITE) and values is None:  # FC 23: its read half
            block = self._hr_block(address, count)
            if not isinstance(block, np.ndarray):
                return block
            registers[off : off + count] = block.tolist()
            return None
        if fc in (6, 16, codec.FC_READ_WRITE) and values is not None:
            n_hr = HR.COUNT if self.map_version >= 2 else HR.FORMAT
            if address + len(values) > n_hr:
                return ExcCodes.ILLEGAL_ADDRESS
            new = self.hr.copy()
            new[address : address + len(values)] = [int(v) for v in values]
            if new[HR.FORMAT] not in (codec.FORMAT_FLOAT32, codec.FORMAT_FIXED16):
                return ExcCodes.ILLEGAL_VALUE
            lines, points, control = int(new[HR.LINES]), int(new[HR.POINTS]), int(new[HR.CONTROL])
            if control not in (0, 1):
                return ExcCodes.ILLEGAL_VALUE
            in_range = 1 <= lines <= self.max_lines and 1 <= points <= self.max_points
            if control == 1 and not in_range:
                return ExcCodes.ILLEGAL_VALUE
            if control == 1 and (address <= HR.CONTROL < address + len(values)):
                self.armed_events.append((True, lines, points))
                # Arming starts a new acquisition: the previous data and any device
                # fault are gone, so a stale map can never pass for the next scan's.
                self.fault_code = 0
                self.means = None
                self._page_line = -1
            elif control == 0 and self.hr[HR.CONTROL] == 1:
                self.armed_events.append((False, lines, points))
            # The page is refilled when it shows another line or format (arming and
            # load() drop it too); selecting the line it shows again keeps it, so FC 23
            # reads of one line (each selecting it) convert the line once.
            if new[HR.LINE_SELECT] != self.hr[HR.LINE_SELECT] \
                    or new[HR.FORMAT] != self.hr[HR.FORMAT]:
                self._page_line = -1
            self.hr[:] = new
            return None
        return ExcCodes.ILLEGAL_FUNCTION

    def _hr_size(self) -> int:
        """Holding registers served: the configuration, and from map version 3 the page
        mirrored at the input registers' addresses (read-only)."""
        if self.map_version >= codec.FC23_MAP_VERSION:
            return IR.DATA + 4 * self.max_points
        return HR.COUNT

    def _hr_block(self, address: int, count: int) -> np.ndarray | ExcCodes:
        """Holding registers ``address`` … ``address + count − 1`` (FC 3, FC 23's read)."""
        if address + count > self._hr_size():
            return ExcCodes.ILLEGAL_ADDRESS
        if address + count <= HR.COUNT:
            return self.hr[address : address + count].astype(np.uint16)
        if address >= HR.PAGE:  # all in the mirrored page: a view, no copy
            line = int(self.hr[HR.LINE_SELECT])
            if self._page_line != line:
                self._fill_page(line)
            return self._page[address : address + count]
        block = np.zeros(count, np.uint16)
        hi = min(HR.COUNT, address + count)
        if address < hi:
            block[: hi - address] = self.hr[address:hi]
        lo = max(address, HR.PAGE)
        if lo < address + count:
            line = int(self.hr[HR.LINE_SELECT])
            if self._page_line != line:
                self._fill_page(line)
            block[lo - address :] = self._page[lo : address + count]
        return block

    def _device(self) -> SimDevice:
        n_input = IR.DATA + 4 * self.max_points
        return SimDevice(
            id=self.unit,
            simdata=(
                [SimData(0, count=16, values=False, datatype=DataType.BITS)],
                [SimData(0, count=16, values=False, datatype=DataType.BITS)],
                [SimData(0, count=self._hr_size(), values=0, datatype=DataType.REGISTERS)],
                [SimData(0, count=n_input, values=0, datatype=DataType.REGISTERS)],
            ),
            action=self._action,
        )

    # ------------------------------------------------------------------ serving

    async def serve_tcp(self, *, server: str = "fast") -> tuple[str, int]:
        """Start Modbus TCP on 127.0.0.1, port 0; return ``(host, port)``.

        ``server="fast"``: the simulator's own pipelining server; ``"pymodbus"``:
        pymodbus' ``ModbusTcpServer`` (one request per connection at a time).
        """
        if server == "fast":
            srv = await asyncio.start_server(self._fast_connection, "127.0.0.1", 0)
            self._fast_servers.append(srv)
            return "127.0.0.1", srv.sockets[0].getsockname()[1]
        if server != "pymodbus":
            raise ValueError(f"server must be 'fast' or 'pymodbus', got {server!r}")
        pm = ModbusTcpServer(self._device(), address=("127.0.0.1", 0))
        await pm.serve_forever(background=True)
        self._servers.append(pm)
        return "127.0.0.1", pm.transport.sockets[0].getsockname()[1]

    # ------------------------------------------------------------------ fast server
    def _read_block(self, fc: int, address: int, count: int) -> np.ndarray | ExcCodes:
        if fc == 3:
            return self._hr_block(address, count)
        if address + count > self._page.size:
            return ExcCodes.ILLEGAL_ADDRESS
        if address + count > IR.PAGE_LINE:
            line = int(self.hr[HR.LINE_SELECT])
            if self._page_line != line:
                self._fill_page(line)
        block = self._page[address : address + count].copy()
        if address < IR.HEADER_COUNT:
            head = np.array(self._header(), np.uint16)
            hi = min(IR.HEADER_COUNT, address + count)
            block[: hi - address] = head[address:hi]
        elif address < IR.PAGE_LINE:
            block[: min(IR.PAGE_LINE, address + count) - address] = 0
        return block

    async def _fast_request(self, frame: bytes) -> bytes:
        """Answer one Modbus TCP request frame (MBAP + PDU)."""
        tid, _proto, _length, unit = mbtcp.MBAP.unpack_from(frame)
        pdu = frame[mbtcp.MBAP.size :]
        fc = pdu[0]

        def reply(body: bytes) -> bytes:
            return mbtcp.MBAP.pack(tid, 0, 1 + len(body), unit) + body

        def exception(code: int) -> bytes:
            return reply(bytes([fc | 0x80, int(code)]))

        for fault in self.faults.take():
            if fault.kind == "exception":
                return exception(fault.code)
            if fault.kind == "stall":
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._closing.wait(), fault.seconds)
            if fault.kind == "disconnect":
                asyncio.get_running_loop().call_soon(self.drop_connections)
                return b""
            if fault.kind == "device_fault":
                self.fault_code = fault.code
        if unit != self.unit:
            return b""  # not for this device: no answer, as on a shared bus
        if fc in (3, 4) and len(pdu) == 5:
            address, count = int.from_bytes(pdu[1:3], "big"), int.from_bytes(pdu[3:5], "big")
            if not 1 <= count <= 125:
                return exception(ExcCodes.ILLEGAL_VALUE)
            block = self._read_block(fc, address, count)
            if not isinstance(block, np.ndarray):
                return exception(block)
            return reply(bytes([fc, 2 * count]) + block.astype(">u2").tobytes())
        if fc == codec.FC_READ_WRITE and self.map_version >= codec.FC23_MAP_VERSION:
            # Read/write multiple registers: the write first, then the read (Modbus spec).
            if len(pdu) < 10 or len(pdu) != 10 + pdu[9] or pdu[9] % 2:
                return exception(ExcCodes.ILLEGAL_VALUE)
            address, count, w_address, w_count = struct.unpack_from(">HHHH", pdu, 1)
            if not 1 <= count <= 125 or not 1 <= w_count <= 121 or 2 * w_count != pdu[9]:
                return exception(ExcCodes.ILLEGAL_VALUE)
            if w_address == HR.LINE_SELECT and w_count == 1:
                # The page read's own selection (what the driver sends): any line may be
                # selected (a line not acquired shows PAGE_LINE 0xFFFF), so no checks.
                line = int.from_bytes(pdu[10:12], "big")
                if line != self.hr[HR.LINE_SELECT]:
                    self.hr[HR.LINE_SELECT] = line
                    self._page_line = -1
            else:
                values = np.frombuffer(pdu, ">u2", offset=10).astype(int).tolist()
                code = self._serve(16, w_address, w_address, w_count, [0] * w_count, values)
                if code is not None:
                    return exception(code)
            block = self._hr_block(address, count)
            if not isinstance(block, np.ndarray):
                return exception(block)
            return reply(bytes([fc, 2 * count]) + block.astype(">u2").tobytes())
        if fc in (6, 16):
            if fc == 6 and len(pdu) == 5:
                address, values = int.from_bytes(pdu[1:3], "big"), [
                    int.from_bytes(pdu[3:5], "big")]
            elif fc == 16 and len(pdu) >= 6 and len(pdu) == 6 + pdu[5] and pdu[5] % 2 == 0:
                address = int.from_bytes(pdu[1:3], "big")
                values = np.frombuffer(pdu, ">u2", offset=6).astype(int).tolist()
                if len(values) != int.from_bytes(pdu[3:5], "big") or not values:
                    return exception(ExcCodes.ILLEGAL_VALUE)
            else:
                return exception(ExcCodes.ILLEGAL_VALUE)
            code = self._serve(fc, address, address, len(values), [0] * len(values), values)
            if code is not None:
                return exception(code)
            echo = pdu[1:5] if fc == 6 else pdu[1:3] + len(values).to_bytes(2, "big")
            return reply(bytes([fc]) + echo)
        return exception(ExcCodes.ILLEGAL_FUNCTION)

    async def _fast_connection(self, reader: asyncio.StreamReader,
                               writer: asyncio.StreamWriter) -> None:
        self._fast_writers.add(writer)
        buf = bytearray()
        try:
            while not self._closing.is_set():
                data = await reader.read(65536)
                if not data:
                    return
                buf += data
                out = []
                pos = 0
                # The requests that arrived together are answered in order, in one write.
                self._inflight += 1
                self._idle.clear()
                try:
                    while len(buf) - pos >= mbtcp.MBAP.size + 1:
                        _tid, proto, length, _unit = mbtcp.MBAP.unpack_from(buf, pos)
                        if proto != 0 or not 2 <= length <= 254:
                            return  # not Modbus: drop the connection
                        end = pos + 6 + length
                        if len(buf) < end:
                            break
                        frame = bytes(buf[pos:end])
                        pos = end
                        out.append(await self._fast_request(frame))
                        if writer.is_closing():
                            return
                finally:
                    del buf[:pos]
                    self._inflight -= 1
                    if not self._inflight:
                        self._idle.set()
                if out:
                    writer.write(b"".join(out))
                    await writer.drain()
        except (ConnectionError, asyncio.CancelledError):
            pass
        finally:
            self._fast_writers.discard(writer)
            writer.close()

    async def serve_rtu_pty(self, *, baudrate: int = 115_200) -> str:
        """Serve Modbus RTU on one end of a pty pair; return the other end's path.

        Two pseudo-terminals are bridged back to back (a null-modem cable): the
        server opens the first slave, the driver the second.
        """
        loop = asyncio.get_running_loop()
        ends = []
        for _ in range(2):
            master, slave = os.openpty()
            tty.setraw(slave)
            os.set_blocking(master, False)
            self._fds += [master, slave]
            ends.append((master, os.ttyname(slave)))
        (m_server, p_server), (m_client, p_client) = ends

        async def pipe(src: int, dst: int) -> None:
            while True:
                fut = loop.create_future()
                loop.add_reader(src, lambda f=fut: f.done() or f.set_result(None))
                try:
                    await fut
                finally:
                    loop.remove_reader(src)
                try:
                    data = os.read(src, 4096)
                except (BlockingIOError, OSError):
                    await asyncio.sleep(0.005)
                    continue
                view = memoryview(data)
                while view:
                    try:
                        view = view[os.write(dst, view) :]
                    except BlockingIOError:
                        await asyncio.sleep(0.001)

        self._bridge_tasks += [
            loop.create_task(pipe(m_server, m_client), name="psd-sim rtu bridge a"),
            loop.create_task(pipe(m_client, m_server), name="psd-sim rtu bridge b"),
        ]
        server = ModbusSerialServer(
            self._device(), framer=FramerType.RTU, port=p_server, baudrate=baudrate
        )
        await server.serve_forever(background=True)
        self._servers.append(server)
        return p_client

    def drop_connections(self) -> None:
        """Close every client connection (a cable pulled or a device reset)."""
        for writer in list(self._fast_writers):
            with contextlib.suppress(Exception):
                writer.transport.abort()
        for server in self._servers:
            for conn in list(getattr(server, "active_connections", {}).values()):
                with contextlib.suppress(Exception):
                    conn.close()

    async def close(self) -> None:
        """Stop serving; wait for requests in flight; close fds and bridge tasks."""
        self._closing.set()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._idle.wait(), 2.0)
        for server in self._servers:
            with contextlib.suppress(Exception):
                await server.shutdown()
        self._servers.clear()
        for srv in self._fast_servers:
            srv.close()
        self.drop_connections()
        for srv in self._fast_servers:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(srv.wait_closed(), 1.0)
        self._fast_servers.clear()
        for task in self._bridge_tasks:
            task.cancel()
        await asyncio.gather(*self._bridge_tasks, return_exceptions=True)
        self._bridge_tasks.clear()
        for _ in range(3):  # let pymodbus' per-request tasks finish their last step
            await asyncio.sleep(0)
        for fd in self._fds:
            with contextlib.suppress(OSError):
                os.close(fd)
        self._fds.clear()

    async def __aenter__(self) -> PsdSimulator:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

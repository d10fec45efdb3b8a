"""PSD device: pymodbus async client (TCP, or RTU over serial) for the register map.

The PSD (thesis 4.4.2) gives, per laser position, the intensity-weighted mean
deflection w = (w_x, w_y). The driver arms an acquisition of M×N points, waits
for the device's line counter, then pages through the lines (``LINE_SELECT``
then X and Y float32 blocks, in reads of ≤ 124 registers) and returns
``float32 (M, N, 2)``, x then y.

Design choices: pymodbus' own retries and automatic reconnect are switched off
(``retries=0``, ``reconnect_delay=0``) so every wait is the caller's explicit
timeout and a reconnect is an explicit ``connect()``, never a background task;
an ``asyncio.Lock`` makes each multi-request operation (select a page, then
read it) atomic per device. Modbus exception replies become
``DeviceFaultError`` naming the function, the address range and the exception.

Over Modbus TCP the data pages are read through ``mbtcp.PipelinedReader``
(``connections`` sockets, ``window`` outstanding transactions each): a line's
reads go out together instead of one round trip at a time, and with register
map version 3 every read is an FC 23 that selects its own line, so the reads of
many lines are pipelined together with no select round trip in between. With
``data_format="fixed16"`` (register map version 2) the means come as int16
fixed point, ``raw / 2**FIXED_SHIFT``, half the registers. Both are documented
in ``REGISTERS.md``; ``connections=0`` keeps the old one-request-at-a-time path.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.errors import (
    AcquisitionError,
    ConnectionLostError,
    DeviceConfigError,
    DeviceError,
    DeviceFaultError,
    DeviceTimeoutError,
    NotConnectedError,
    ProtocolError,
)
from drivers.psd import codec, mbtcp
from drivers.psd.codec import HR, IR, Status

__all__ = ["PsdDevice", "PsdInfo", "PsdStatus"]

_log = logging.getLogger(__name__)

@dataclass(frozen=True, slots=True)
class PsdInfo:
    """Identity and limits read on connect."""

    map_version: int
    max_lines: int
    max_points: int
    #: Fixed-point means are raw / 2**fixed_shift (map version 2; 0 on version 1).
    fixed_shift: int = 0


@dataclass(frozen=True, slots=True)
class PsdStatus:
    """Decoded ``IR.STATUS`` and the line counter."""

    armed: bool
    acquiring: bool
    complete: bool
    fault: bool
    lines_done: int
    fault_code: int


class PsdDevice:
    """Async Modbus driver for the PSD.

    Use ``PsdDevice.tcp(host, port)`` or ``PsdDevice.rtu(port, baudrate)``.

    Parameters
    ----------
    client_factory : callable
        Builds a fresh, unconnected pymodbus async client (one per ``connect``).
    description : str
        Where the device is (``"modbus tcp 127.0.0.1:5020 unit 1"``), for errors.
    name : str
        Device name in errors.
    unit : int
        Modbus unit (device) id.
    word_order : {"big", "little"}
        Order of the two registers of a float32: ``big`` = high word first.
    timeout_s : float
        Per-request timeout.
    """

    def __init__(
        self,
        client_factory: Callable[[float], Any],
        *,
        description: str,
        name: str = "psd",
        unit: int = 1,
        word_order: str = "big",
        timeout_s: float = 1.0,
        bulk_factory: Callable[[], mbtcp.PipelinedReader] | None = None,
        data_format: str = "float32",
    ) -> None:
        if data_format not in ("float32", "fixed16"):
            raise ValueError(f"data_format must be 'float32' or 'fixed16', got {data_format!r}")
        if not 0 <= unit <= 247:
            raise ValueError(f"Modbus unit id must be in 0..247, got {unit}")
        if timeout_s <= 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        self._factory = client_factory
        self.description = description
        self.name = name
        self.unit = unit
        self.word_order = codec.check_word_order(word_order)
        self.timeout_s = timeout_s
        self._info: PsdInfo | None = None
        self.requests = 0
        self.data_format = data_format
        self._bulk_factory = bulk_factory
        self._bulk: mbtcp.PipelinedReader | None = None
        #: Lines per pipelined batch of FC 23 reads (map version 3 over TCP): a batch
        #: never passes the line counter, which is read again when the next line is not
        #: yet released (with the PSD's fault bit), as on the line-by-line path.
        self.lines_per_batch = 32
        self._client: Any = None
        self._lock = asyncio.Lock()

    @classmethod
    def tcp(
        cls,
        host: str,
        port: int,
        *,
        unit: int = 1,
        word_order: str = "big",
        timeout_s: float = 1.0,
        name: str = "psd",
        connections: int = 1,
        window: int = 8,
        data_format: str = "float32",
    ) -> PsdDevice:
        """A PSD behind Modbus TCP.

        ``connections`` parallel sockets with ``window`` outstanding transactions
        each read the data pages (``connections=0``: one request at a time over the
        pymodbus client, as before); ``window=1`` for a PSD that answers one request
        per connection at a time. ``data_format="fixed16"``: 16-bit means (map v2).
        """
        from pymodbus.client import AsyncModbusTcpClient

        description = f"modbus tcp {host}:{port} unit {unit}"

        def factory(timeout: float) -> Any:
            return AsyncModbusTcpClient(
                host, port=port, timeout=timeout, retries=0, reconnect_delay=0, name=name
            )

        def bulk() -> mbtcp.PipelinedReader:
            return mbtcp.PipelinedReader(host, port, unit=unit, connections=connections,
                                         window=window, timeout_s=timeout_s, name=name,
                                         description=description)

        if connections:
            bulk()  # validate the numbers now, not at the first connect
        return cls(
            factory,
            description=description,
            name=name,
            unit=unit,
            word_order=word_order,
            timeout_s=timeout_s,
            bulk_factory=bulk if connections else None,
            data_format=data_format,
        )

    @classmethod
    def rtu(
        cls,
        port: str,
        baudrate: int = 115_200,
        *,
        parity: str = "N",
        stopbits: int = 1,
        unit: int = 1,
        word_order: str = "big",
        timeout_s: float = 1.0,
        name: str = "psd",
    ) -> PsdDevice:
        """A PSD on a serial line with Modbus RTU framing (``port``: device path)."""
        from pymodbus.client import AsyncModbusSerialClient

        def factory(timeout: float) -> Any:
            return AsyncModbusSerialClient(
                port,
                baudrate=baudrate,
                parity=parity,
                stopbits=stopbits,
                timeout=timeout,
                retries=0,
                reconnect_delay=0,
                name=name,
            )

        return cls(
            factory,
            description=f"modbus rtu {port} @ {baudrate} unit {unit}",
            name=name,
            unit=unit,
            word_order=word_order,
            timeout_s=timeout_s,
        )

    # ------------------------------------------------------------------ plumbing

    def _err(self, cls: type[DeviceError], message: str, hint: str) -> DeviceError:
        return cls(message, device=self.name, hint=hint)

    async def _call(self, what: str, method: str, *args: Any, **kwargs: Any) -> Any:
        """One Modbus request with the driver's error mapping."""
        from pymodbus.exceptions import ConnectionException, ModbusException, ModbusIOException

        client = self._client
        if client is None or not client.connected:
            raise self._err(
                ConnectionLostError if client is not None else NotConnectedError,
                f"not connected to {self.description} ({what})",
                "call connect() (again) and retry",
            )
        self.requests += 1
        try:
            response = await getattr(client, method)(*args, device_id=self.unit, **kwargs)
        except ConnectionException as exc:
            raise self._err(
                ConnectionLostError,
                f"link to {self.description} lost during {what}: {exc}",
                "check the network or cable, then reconnect",
            ) from exc
        except ModbusIOException as exc:
            if client.connected:
                raise self._err(
                    DeviceTimeoutError,
                    f"no answer to {what} within {self.timeout_s:g} s from {self.description}",
                    "check the unit id and that the PSD is powered; reconnect and retry",
                ) from exc
            raise self._err(
                ConnectionLostError,
                f"link to {self.description} lost during {what}",
                "check the network or cable, then reconnect",
            ) from exc
        except ModbusException as exc:
            raise self._err(
                ProtocolError, f"Modbus error during {what}: {exc}", "reconnect and retry"
            ) from exc
        if response.isError():
            code = int(getattr(response, "exception_code", 0))
            raise mbtcp.modbus_fault(self.name, self.description, what, code)
        return response

    async def _read_input(self, address: int, count: int) -> list[int]:
        response = await self._call(
            f"read input registers {address}..{address + count - 1}",
            "read_input_registers",
            address,
            count=count,
        )
        regs = response.registers
        if len(regs) != count:
            raise self._err(
                ProtocolError,
                f"asked {self.description} for {count} registers at {address}, got {len(regs)}",
                "reconnect and retry",
            )
        return regs

    async def _write(self, address: int, values: list[int]) -> None:
        await self._call(
            f"write holding registers {address}..{address + len(values) - 1} = {values}",
            "write_registers",
            address,
            values,
        )

    @property
    def info(self) -> PsdInfo | None:
        """The identity registers read at ``connect``; ``None`` while not connected."""
        return self._info if self._client is not None else None

    @property
    def connected(self) -> bool:
        return self.info is not None and bool(getattr(self._client, "connected", True))

    def _need_info(self) -> PsdInfo:
        info = self.info
        if info is None:
            raise self._err(NotConnectedError, f"{self.description} not connected", "connect()")
        return info

    # ------------------------------------------------------------------ public API

    async def connect(self, timeout_s: float | None = None) -> PsdInfo:
        """Open (or re-open) the link and read the identity registers."""
        timeout = self.timeout_s if timeout_s is None else timeout_s
        async with self._lock:
            await self._close_client()
            client = self._factory(timeout)
            try:
                ok = await asyncio.wait_for(client.connect(), timeout + 0.5)
            except TimeoutError:
                ok = False
            if not ok:
                client.close()
                raise self._err(
                    NotConnectedError,
                    f"cannot connect to {self.description} within {timeout:g} s",
                    "check the address/port, that the PSD is powered, and the cable",
                )
            self._client = client
            try:
                regs = await self._read_input(IR.DEVICE_ID, IR.HEADER_COUNT)
            except BaseException:
                await self._close_client()
                raise
            if regs[IR.DEVICE_ID] != codec.DEVICE_ID:
                await self._close_client()
                raise self._err(
                    NotConnectedError,
                    f"{self.description} has device id 0x{regs[0]:04X}, a PSD has "
                    f"0x{codec.DEVICE_ID:04X}",
                    "the address or unit id points at another device",
                )
            version = regs[IR.MAP_VERSION]
            if version not in codec.MAP_VERSIONS:
                await self._close_client()
                raise self._err(
                    NotConnectedError,
                    f"{self.description} uses register map version {version}, "
                    f"this driver knows versions {', '.join(map(str, codec.MAP_VERSIONS))}",
                    "update the driver or the PSD firmware",
                )
            if self.data_format == "fixed16" and version < 2:
                await self._close_client()
                raise self._err(
                    DeviceConfigError,
                    f"{self.description} has register map version {version}: no 16-bit means",
                    "use data_format float32 with this PSD",
                )
            shift = regs[IR.FIXED_SHIFT] if version >= 2 else 0
            if self._bulk_factory is not None:
                self._bulk = self._bulk_factory()
                try:
                    await self._bulk.connect()
                except BaseException:
                    self._bulk = None
                    await self._close_client()
                    raise
            self._info = PsdInfo(version, regs[IR.MAX_LINES], regs[IR.MAX_POINTS], shift)
            return self._info

    async def arm(self, lines: int, points: int) -> None:
        """Configure and arm an acquisition of ``lines`` × ``points`` samples."""
        info = self._need_info()
        for what, value, limit in (
            ("lines", lines, info.max_lines),
            ("points", points, info.max_points),
        ):
            if not 1 <= value <= limit:
                raise self._err(
                    DeviceConfigError,
                    f"{what}={value} outside 1..{limit}",
                    f"this PSD supports at most {limit} {what}",
                )
        async with self._lock:
            if info.map_version >= 2:
                await self._write(HR.LINES, [lines, points, 1, 0, self._format])
            else:
                await self._write(HR.LINES, [lines, points, 1])

    @property
    def _format(self) -> int:
        return codec.FORMAT_FIXED16 if self.data_format == "fixed16" else codec.FORMAT_FLOAT32

    async def status(self) -> PsdStatus:
        """Status bits and line counter."""
        self._need_info()
        async with self._lock:
            return await self._status()

    async def _status(self) -> PsdStatus:
        regs = await self._read_input(IR.STATUS, IR.FAULT_CODE - IR.STATUS + 1)
        bits = regs[0]
        return PsdStatus(
            armed=bool(bits & Status.ARMED),
            acquiring=bool(bits & Status.ACQUIRING),
            complete=bool(bits & Status.COMPLETE),
            fault=bool(bits & Status.FAULT),
            lines_done=regs[IR.LINES_DONE - IR.STATUS],
            fault_code=regs[IR.FAULT_CODE - IR.STATUS],
        )

    def _page_reads(self, points: int, info: PsdInfo) -> tuple[list, list]:
        fmt = self._format
        n_regs = codec.registers_per_value(fmt) * points
        limit = codec.MAX_REGS_PER_READ if fmt == codec.FORMAT_FIXED16 else None
        kw = {"limit": limit} if limit else {}
        first = IR.PAGE_LINE
        return (codec.chunks(first, IR.DATA - first + n_regs, **kw),
                codec.chunks(codec.y_base(info.max_points, fmt), n_regs, **kw))

    def _page_values(self, line: int, x_regs: Any, y_regs: Any, points: int) -> np.ndarray:
        x_regs = np.asarray(x_regs, np.uint16)
        page_line, page_points = int(x_regs[0]), int(x_regs[1])
        if page_line != line or page_points < points:
            raise self._err(
                AcquisitionError,
                f"asked for line {line} ({points} points), the page shows line {page_line} "
                f"({page_points} points)",
                "another client may be driving the PSD; reconnect and re-read",
            )
        out = np.empty((points, 2), dtype=np.float32)
        x_regs = x_regs[IR.DATA - IR.PAGE_LINE :]
        if self._format == codec.FORMAT_FIXED16:
            shift = self._need_info().fixed_shift
            out[:, 0] = codec.fixed_to_floats(x_regs, shift)
            out[:, 1] = codec.fixed_to_floats(y_regs, shift)
            if np.isnan(out).any():
                bad = int(np.flatnonzero(np.isnan(out).any(axis=1))[0])
                raise self._err(
                    AcquisitionError,
                    f"line {line}: PSD mean at point {bad} is outside the 16-bit range "
                    f"±{32767 / (1 << shift):.4g}",
                    "read with data_format float32, or lower the PSD's FIXED_SHIFT",
                )
        else:
            out[:, 0] = codec.registers_to_floats(x_regs, self.word_order)
            out[:, 1] = codec.registers_to_floats(y_regs, self.word_order)
        return out

    async def _read_page(self, line: int, points: int, info: PsdInfo) -> np.ndarray:
        x_chunks, y_chunks = self._page_reads(points, info)
        if self._bulk is not None:
            await self._bulk.write(HR.LINE_SELECT, [line])
            reads = [mbtcp.Read(4, c.address, c.count) for c in (*x_chunks, *y_chunks)]
            blocks = await self._bulk.read(reads)
            self.requests += 1 + len(reads)
            x = np.concatenate(blocks[: len(x_chunks)])
            return self._page_values(line, x, np.concatenate(blocks[len(x_chunks):]), points)
        await self._write(HR.LINE_SELECT, [line])
        x_regs: list[int] = []
        for chunk in x_chunks:
            x_regs += await self._read_input(chunk.address, chunk.count)
        y_regs: list[int] = []
        for chunk in y_chunks:
            y_regs += await self._read_input(chunk.address, chunk.count)
        return self._page_values(line, x_regs, y_regs, points)

    async def _read_pages(self, first: int, end: int, points: int, info: PsdInfo,
                          out: np.ndarray) -> None:
        """Lines ``first`` … ``end − 1`` into ``out``, every read an FC 23 that selects its
        line and reads part of the page mirrored in the holding registers (map v3)."""
        assert self._bulk is not None
        x_chunks, y_chunks = self._page_reads(points, info)
        nx, per_line = len(x_chunks), len(x_chunks) + len(y_chunks)
        reads = [mbtcp.Read(codec.FC_READ_WRITE, c.address, c.count, HR.LINE_SELECT, (line,))
                 for line in range(first, end) for c in (*x_chunks, *y_chunks)]
        blocks = await self._bulk.read_raw(reads)
        self.requests += len(reads)
        for k, line in enumerate(range(first, end)):
            b = blocks[k * per_line : (k + 1) * per_line]
            out[line] = self._page_values(line, np.frombuffer(b"".join(b[:nx]), ">u2"),
                                          np.frombuffer(b"".join(b[nx:]), ">u2"), points)

    async def read_means(self, lines: int, points: int, *, timeout_s: float) -> np.ndarray:
        """Wait for the acquisition and read every line's mean deflection.

        Parameters
        ----------
        lines, points : int
            M and N of the armed acquisition.
        timeout_s : float
            Limit for waiting and reading together.

        Returns
        -------
        ndarray of shape (M, N, 2), float32
            ``[..., 0]`` x-tangent, ``[..., 1]`` y-tangent.

        Raises
        ------
        DeviceTimeoutError
            The line counter did not reach ``lines`` in time (nothing partial is returned).
        DeviceFaultError, ConnectionLostError, AcquisitionError
            Modbus exception, lost link, a page that does not match the request,
            or a device fault during the acquisition.
        """
        info = self._need_info()
        if not (1 <= lines <= info.max_lines and 1 <= points <= info.max_points):
            raise self._err(
                DeviceConfigError,
                f"{lines}×{points} outside the PSD's {info.max_lines}×{info.max_points}",
                "read what was armed",
            )
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        out = np.empty((lines, points, 2), dtype=np.float32)
        async with self._lock:
            hr = (await self._call("read configuration", "read_holding_registers", HR.LINES,
                                   count=HR.COUNT)).registers
            if (hr[HR.LINES], hr[HR.POINTS]) != (lines, points):
                raise self._err(
                    AcquisitionError,
                    f"PSD is armed for {hr[HR.LINES]}×{hr[HR.POINTS]}, asked to read "
                    f"{lines}×{points}",
                    "call arm() with the scan's lines and points before scanning",
                )
            # Map version 3 over TCP: each read selects its own line (FC 23), so the reads
            # of many lines are pipelined together; otherwise select, read, line by line.
            fc23 = self._bulk is not None and info.map_version >= codec.FC23_MAP_VERSION
            available = m = 0
            while m < lines:
                # Read lines as the counter releases them, so reading overlaps the scan.
                while available <= m:
                    st = await self._status()
                    if st.fault:
                        raise self._err(
                            DeviceFaultError,
                            f"PSD reports fault code {st.fault_code} after {st.lines_done} of "
                            f"{lines} lines",
                            "check the PSD and its trigger cable; re-arm and rescan",
                        )
                    if not st.armed and st.lines_done < lines:
                        raise self._err(
                            AcquisitionError,
                            f"PSD is not armed and holds {st.lines_done} of {lines} lines",
                            "call arm() before the scan",
                        )
                    available = st.lines_done
                    if available > m:
                        break
                    if loop.time() >= deadline:
                        raise self._err(
                            DeviceTimeoutError,
                            f"PSD acquired {available} of {lines} lines within {timeout_s:g} s",
                            "check that the scanner ran with psd=True and triggers the PSD",
                        )
                    await asyncio.sleep(min(0.01, max(0.0, deadline - loop.time())))
                if loop.time() >= deadline:
                    raise self._err(
                        DeviceTimeoutError,
                        f"reading {lines} PSD lines took longer than {timeout_s:g} s "
                        f"({m} read)",
                        "raise timeout_s: Modbus moves at most 62 floats per request",
                    )
                if fc23:
                    end = min(available, m + self.lines_per_batch, lines)
                    await self._read_pages(m, end, points, info, out)
                    m = end
                else:
                    out[m] = await self._read_page(m, points, info)
                    m += 1
        return out

    async def stop(self, success: bool = True) -> None:
        """Disarm (CONTROL = 0). Never raises."""
        if self._client is None or not self._client.connected:
            return
        try:
            await asyncio.wait_for(self._write(HR.CONTROL, [0]), self.timeout_s + 0.5)
        except Exception as exc:
            _log.warning("%s: disarm failed: %s", self.name, exc)

    async def _close_client(self) -> None:
        bulk, self._bulk = self._bulk, None
        if bulk is not None:
            await bulk.close()
        client, self._client = self._client, None
        if client is not None:
            with contextlib.suppress(Exception):
                client.close()
            await asyncio.sleep(0)  # let the transport's connection_lost run

    async def close(self) -> None:
        """Close the link (no disarm: call ``stop`` first if needed)."""
        await self._close_client()
        self._info = None

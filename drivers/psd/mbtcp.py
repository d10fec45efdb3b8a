"""Modbus TCP framing (sans-IO) and a pipelined bulk reader for the PSD's data pages.

Why not pymodbus here: pymodbus 3.16's client runs one transaction at a time
per connection (``TransactionManager.execute`` holds an ``asyncio.Lock`` and a
single ``response_future`` while it waits), and decodes each register with its
own ``struct`` call. Modbus TCP itself allows several outstanding transactions
on one connection — the MBAP header's transaction id pairs each response with
its request — so the bulk read of a PSD map goes through this small client:
up to ``window`` requests in flight on each of ``connections`` sockets, and
responses decoded with one ``numpy.frombuffer`` each. Everything else the PSD
does (identity, arming, status, faults) stays on the pymodbus client.

A server that handles one request per connection at a time (pymodbus' own
server is one) still works with ``window=1``: the parallel connections then
carry the concurrency. The codec below is pure functions and one decoder
class, so it is tested with literal bytes and fuzzed like the scanner codec.
"""

from __future__ import annotations

import asyncio
import contextlib
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from drivers.errors import (
    ConnectionLostError,
    DeviceFaultError,
    DeviceTimeoutError,
    NotConnectedError,
    ProtocolError,
)

__all__ = [
    "MBAP",
    "ExceptionReply",
    "PipelinedReader",
    "Read",
    "Reply",
    "ResponseDecoder",
    "encode_read",
    "encode_read_write",
    "encode_write",
    "modbus_fault",
]

#: transaction id, protocol id (0), length (unit + PDU), unit id
MBAP = struct.Struct(">HHHB")
_REQ = struct.Struct(">BHH")  # function, address, count
_WRITE = struct.Struct(">BHHB")  # FC 16: function, address, count, byte count
#: FC 23: function, read address, read count, write address, write count, byte count
_READ_WRITE = struct.Struct(">BHHHHB")
#: Largest PDU Modbus allows (253 bytes): 125 registers in a read response.
MAX_PDU = 253
READ_FUNCTIONS = (3, 4)
#: Read/write multiple registers: the write is done before the read, in one transaction.
READ_WRITE = 23

EXCEPTION_NAMES = {
    1: "ILLEGAL_FUNCTION",
    2: "ILLEGAL_DATA_ADDRESS",
    3: "ILLEGAL_DATA_VALUE",
    4: "SERVER_DEVICE_FAILURE",
    5: "ACKNOWLEDGE",
    6: "SERVER_DEVICE_BUSY",
    8: "MEMORY_PARITY_ERROR",
    10: "GATEWAY_PATH_UNAVAILABLE",
    11: "GATEWAY_TARGET_NO_RESPONSE",
}
EXCEPTION_HINTS = {
    1: "the device does not support this function; check the PSD model and register map",
    2: "the register range is outside the device's map; check max points and the map version",
    3: "a value is out of range; check lines and points against the device limits",
    4: "the PSD reports an internal failure; power-cycle it and reconnect",
    6: "the PSD is busy; retry after the acquisition finishes",
    11: "the gateway got no answer from the PSD; check the RS-485 line and unit id",
}


def modbus_fault(device: str, description: str, what: str, code: int) -> DeviceFaultError:
    """The driver's error for a Modbus exception reply ``code`` to request ``what``."""
    name = EXCEPTION_NAMES.get(code, f"0x{code:02X}")
    return DeviceFaultError(
        f"{description} answered {what} with Modbus exception {code} ({name})",
        device=device,
        hint=EXCEPTION_HINTS.get(code, "see the PSD manual for this exception code"),
        device_code=code,
    )


def encode_read(tid: int, unit: int, function: int, address: int, count: int) -> bytes:
    """An FC 3 / FC 4 request for ``count`` (1..125) registers at ``address``."""
    if function not in READ_FUNCTIONS:
        raise ValueError(f"function {function} is not a register read (3 or 4)")
    if not 1 <= count <= 125 or not 0 <= address <= 0xFFFF - count + 1:
        raise ValueError(f"register range {address}+{count} is not a valid Modbus read")
    return MBAP.pack(tid & 0xFFFF, 0, 1 + _REQ.size, unit) + _REQ.pack(function, address, count)


def encode_read_write(tid: int, unit: int, address: int, count: int, write_address: int,
                      values: Sequence[int]) -> bytes:
    """An FC 23 request: write ``values`` (1..121 registers) at ``write_address``, then
    read ``count`` (1..125) holding registers at ``address``, in one transaction."""
    if not 1 <= count <= 125 or not 0 <= address <= 0xFFFF - count + 1:
        raise ValueError(f"register range {address}+{count} is not a valid Modbus read")
    if not 1 <= len(values) <= 121 or not 0 <= write_address <= 0xFFFF - len(values) + 1:
        raise ValueError(f"FC 23 writes 1..121 registers inside the map, got {len(values)} at "
                         f"{write_address}")
    body = struct.pack(f">{len(values)}H", *values)
    pdu = _READ_WRITE.pack(READ_WRITE, address, count, write_address, len(values),
                           len(body)) + body
    return MBAP.pack(tid & 0xFFFF, 0, 1 + len(pdu), unit) + pdu


def encode_write(tid: int, unit: int, address: int, values: Sequence[int]) -> bytes:
    """An FC 16 request writing ``values`` (1..123 registers) from ``address``."""
    if not 1 <= len(values) <= 123:
        raise ValueError(f"FC 16 writes 1..123 registers, got {len(values)}")
    body = np.asarray(values, dtype=">u2").tobytes()
    pdu = _WRITE.pack(16, address, len(values), len(body)) + body
    return MBAP.pack(tid & 0xFFFF, 0, 1 + len(pdu), unit) + pdu


class Reply(NamedTuple):
    """A normal response: ``tid``, ``unit``, ``function`` and the PDU's data after it.

    (A named tuple, not a dataclass: one is made per response, 47 000 per map.)"""

    tid: int
    unit: int
    function: int
    data: bytes

    def payload(self) -> bytes:
        """The register bytes of a read response, big-endian (checks the byte count)."""
        data = self.data
        if not data or data[0] != len(data) - 1 or data[0] % 2:
            raise ProtocolError(
                f"read response (tid {self.tid}) byte count does not match its "
                f"{len(data) - 1} data bytes", device="psd",
                hint="the PSD's Modbus framing is broken; reconnect")
        return data[1:]

    def registers(self) -> np.ndarray:
        """Registers of a read response as uint16 (checks the byte count)."""
        return np.frombuffer(self.payload(), dtype=">u2").astype(np.uint16)


class ExceptionReply(NamedTuple):
    """An exception response (function | 0x80) with its exception ``code``."""

    tid: int
    unit: int
    function: int
    code: int


class ResponseDecoder:
    """Cuts a Modbus TCP byte stream into responses (``feed`` returns those completed).

    A header that cannot be Modbus (protocol id not 0, a length outside
    2..254) raises ``ProtocolError``: TCP does not lose or reorder bytes, so
    the stream cannot be resynchronised and the connection must be dropped.
    """

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes | bytearray | memoryview) -> list[Reply | ExceptionReply]:
        buf = self._buf
        buf += data
        out: list[Reply | ExceptionReply] = []
        pos = 0
        try:
            while len(buf) - pos >= MBAP.size + 1:
                tid, proto, length, unit = MBAP.unpack_from(buf, pos)
                if proto != 0 or not 2 <= length <= MAX_PDU + 1:
                    raise ProtocolError(
                        f"not a Modbus TCP header (protocol id {proto}, length {length})",
                        device="psd", hint="check the port: is this the PSD? reconnect")
                end = pos + 6 + length
                if len(buf) < end:
                    break
                function = buf[pos + MBAP.size]
                body = bytes(buf[pos + MBAP.size + 1 : end])
                pos = end
                if function & 0x80:
                    if len(body) != 1:
                        raise ProtocolError(
                            f"exception response (tid {tid}) of {len(body)} bytes, expected 1",
                            device="psd", hint="reconnect")
                    out.append(ExceptionReply(tid, unit, function & 0x7F, body[0]))
                else:
                    out.append(Reply(tid, unit, function, body))
        finally:
            del buf[:pos]
        return out


@dataclass(slots=True)  # not frozen: a frozen dataclass is slow to make (46 000 a map)
class Read:
    """One register read of a batch: ``function`` 3 or 4, ``address``, ``count``; or
    ``function`` 23 (``READ_WRITE``), which first writes ``values`` at ``write_address``
    and then reads ``count`` holding registers at ``address``, in one transaction."""

    function: int
    address: int
    count: int
    write_address: int = 0
    values: tuple[int, ...] = ()

    def encode(self, tid: int, unit: int) -> bytes:
        if self.function == READ_WRITE:
            return encode_read_write(tid, unit, self.address, self.count, self.write_address,
                                     self.values)
        return encode_read(tid, unit, self.function, self.address, self.count)

    def describe(self) -> str:
        """What the request does, for error messages."""
        last = self.address + self.count - 1
        if self.function == READ_WRITE:
            return (f"write holding registers {self.write_address}.."
                    f"{self.write_address + len(self.values) - 1} = {list(self.values)} and read "
                    f"holding registers {self.address}..{last} (FC 23)")
        kind = "input" if self.function == 4 else "holding"
        return f"read {kind} registers {self.address}..{last}"


class _Conn:
    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader = reader
        self.writer = writer
        self.decoder = ResponseDecoder()
        self.tid = 0

    def next_tid(self) -> int:
        self.tid = (self.tid % 0xFFFF) + 1
        return self.tid


class PipelinedReader:
    """Bulk register reads over ``connections`` Modbus TCP sockets, ``window`` in flight each.

    Parameters
    ----------
    host, port : str, int
        The PSD's Modbus TCP address.
    unit : int
        Modbus unit id.
    connections : int
        Parallel TCP connections (1..16).
    window : int
        Outstanding transactions per connection (1..64); 1 for servers that
        answer one request per connection at a time.
    timeout_s : float
        Longest wait for any one response.
    name, description : str
        For error messages.
    """

    def __init__(
        self,
        host: str,
        port: int,
        *,
        unit: int = 1,
        connections: int = 4,
        window: int = 8,
        timeout_s: float = 1.0,
        name: str = "psd",
        description: str = "",
    ) -> None:
        if not 1 <= connections <= 16:
            raise ValueError(f"connections must be in 1..16, got {connections}")
        if not 1 <= window <= 64:
            raise ValueError(f"window must be in 1..64, got {window}")
        if timeout_s <= 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        self.host, self.port, self.unit = host, port, unit
        self.connections, self.window, self.timeout_s = connections, window, timeout_s
        self.name = name
        self.description = description or f"modbus tcp {host}:{port} unit {unit}"
        self.requests = 0
        self._conns: list[_Conn] = []

    @property
    def connected(self) -> bool:
        return bool(self._conns)

    async def connect(self) -> None:
        await self.close()
        try:
            for _ in range(self.connections):
                reader, writer = await asyncio.wait_for(
                    asyncio.open_connection(self.host, self.port), self.timeout_s)
                self._conns.append(_Conn(reader, writer))
        except (OSError, TimeoutError) as exc:
            await self.close()
            raise NotConnectedError(
                f"cannot open {self.connections} connections to {self.description}: {exc}",
                device=self.name,
                hint="check the address/port and the PSD's connection limit "
                     "(lower psd connections)") from exc

    async def close(self) -> None:
        conns, self._conns = self._conns, []
        for c in conns:
            c.writer.close()
        for c in conns:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(c.writer.wait_closed(), 0.5)

    async def write(self, address: int, values: Sequence[int]) -> None:
        """FC 16 on the first connection (used to select a page)."""
        await self._batch(self._conns[:1], [(encode_write, address, list(values))])

    async def read(self, reads: Sequence[Read]) -> list[np.ndarray]:
        """Run ``reads`` spread over the connections; registers in the order asked."""
        return [np.frombuffer(b, dtype=">u2").astype(np.uint16)
                for b in await self.read_raw(reads)]

    async def read_raw(self, reads: Sequence[Read]) -> list[bytes]:
        """As :meth:`read`, each read's registers as their big-endian bytes (2 a register):
        a caller that joins the reads of a page decodes it with one ``numpy`` call."""
        return await self._batch(self._conns, [(None, r) for r in reads])

    async def _batch(self, conns: list[_Conn], jobs: list) -> list[bytes]:
        if not conns:
            raise NotConnectedError(f"{self.description} bulk link not connected",
                                    device=self.name, hint="call connect() first")
        results: list[bytes] = [b""] * len(jobs)
        share = [list(range(i, len(jobs), len(conns))) for i in range(len(conns))]
        try:
            faults = await asyncio.gather(*(self._run(c, idx, jobs, results)
                                            for c, idx in zip(conns, share, strict=True) if idx))
        except BaseException:
            # Responses may still be in flight: the link cannot be trusted now.
            await self.close()
            raise
        for fault in faults:
            if fault is not None:  # every connection drained: the link is still in step
                raise fault
        return results

    async def _run(self, conn: _Conn, idx: list[int], jobs: list,
                   results: list) -> DeviceFaultError | None:
        """Run this connection's share; a Modbus exception reply stops new requests and is
        returned once the outstanding ones are answered (other failures raise).

        Per request this costs one encode, one dict entry and one decode: the text that
        names a request is made only when an error needs it (a map is 47 000 requests)."""
        pending: dict[int, int] = {}  # tid -> job index
        fault: DeviceFaultError | None = None
        unit, window = self.unit, self.window
        # Refill once half the window is answered: each send then carries several
        # requests, so both ends make fewer system calls and wake-ups per request.
        refill = window // 2
        nxt = 0
        while (nxt < len(idx) and fault is None) or pending:
            out: list[bytes] = []
            while (nxt < len(idx) and len(pending) < window and fault is None
                   and (out or len(pending) <= refill)):
                j = idx[nxt]
                nxt += 1
                tid = conn.next_tid()
                kind, *args = jobs[j]
                if kind is None:
                    out.append(args[0].encode(tid, unit))
                else:
                    address, values = args
                    out.append(encode_write(tid, unit, address, values))
                pending[tid] = j
            if out:
                conn.writer.write(b"".join(out))
                self.requests += len(out)
            try:
                async with asyncio.timeout(self.timeout_s):  # no Task per read (wait_for)
                    data = await conn.reader.read(65536)
            except TimeoutError as exc:
                raise DeviceTimeoutError(
                    f"no answer to {_describe(jobs[pending[next(iter(pending))]])} within "
                    f"{self.timeout_s:g} s from {self.description}", device=self.name,
                    hint="check that the PSD is powered; if it answers one request at a "
                         "time, set the PSD's window to 1") from exc
            except OSError as exc:
                raise ConnectionLostError(f"link to {self.description} lost: {exc}",
                                          device=self.name, hint="reconnect") from exc
            if not data:
                raise ConnectionLostError(f"link to {self.description} lost: the PSD closed it",
                                          device=self.name,
                                          hint="check the network or cable, then reconnect")
            for reply in conn.decoder.feed(data):
                j = pending.pop(reply.tid, -1)
                if j < 0:
                    raise ProtocolError(
                        f"{self.description} answered transaction {reply.tid}, which is not "
                        "outstanding", device=self.name, hint="reconnect")
                if isinstance(reply, ExceptionReply):
                    fault = fault or modbus_fault(self.name, self.description,
                                                  _describe(jobs[j]), reply.code)
                    continue
                if reply.unit != unit:
                    raise ProtocolError(f"{_describe(jobs[j])}: answer from unit {reply.unit}, "
                                        f"asked {unit}", device=self.name, hint="check unit ids")
                if jobs[j][0] is None:
                    regs = reply.payload()
                    if len(regs) != 2 * jobs[j][1].count:
                        raise ProtocolError(
                            f"{_describe(jobs[j])}: got {len(regs) // 2} registers from "
                            f"{self.description}", device=self.name, hint="reconnect and retry")
                    results[j] = regs
        return fault


def _describe(job: tuple) -> str:
    """Name a batch job (a ``Read``, or an FC 16 write) for an error message."""
    kind, *args = job
    if kind is None:
        return args[0].describe()
    address, values = args
    return f"write holding registers {address}..{address + len(values) - 1}"

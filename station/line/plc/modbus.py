"""The classic vision handshake for PLCs, served as Modbus TCP holding registers.

A pymodbus ``ModbusTcpServer`` whose ``SimDevice`` action serves every request
from :attr:`ModbusHandshake.hr` (one list of 32 registers from address 0) and
reacts to the PLC's writes in the request itself: a rising TRIGGER edge queues
a job on the same :class:`~station.runtime.Station` as REST and OPC UA (so the
edge-to-queue path has no polling delay), RESET and HALT edges call the
station's reset and halt. Results come back from the station's event bus.
The PLC owns registers 0–9 (writes elsewhere answer ILLEGAL ADDRESS); the
station owns 10–31. ``REGISTERS.md`` is the PLC programmer's reference.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from enum import IntEnum, IntFlag
from typing import Any

from pymodbus.constants import ExcCodes
from pymodbus.simulator import DataType, SimData, SimDevice

from drivers.errors import StationError
from station.errors import ConflictError, NotFoundError, QueueFullError, StateError
from station.events import Event
from station.line import figures
from station.line.plc.guard import GuardedTcpServer
from station.state import State

__all__ = ["HR", "Control", "ErrorCode", "ModbusHandshake", "Optics", "ResultCode", "Status",
           "figure_registers"]

log = logging.getLogger("station.line.plc")


class HR(IntEnum):
    """Holding register addresses (0-based, as on the wire)."""

    # PLC → station
    CONTROL = 0
    RECIPE_NO = 1
    PART_ID_HI = 2
    PART_ID_LO = 3
    PLC_END = 10  # first station-owned register
    # station → PLC
    STATUS = 10
    STATE = 11
    HEARTBEAT = 12
    RESULT_SEQ = 13
    DEFECT_COUNT = 14
    RESULT_CODE = 15
    ERROR_CODE = 16
    ACTIVE_RECIPE_NO = 17
    RESULT_PART_ID_HI = 18
    RESULT_PART_ID_LO = 19
    CONDITION_COUNT = 20
    CYCLE_MS = 21
    # the last result's figures (issue 24): lens metrology and defects per class
    OPTICS = 22
    POWER_CDPT = 23
    POWER_ERROR_BP = 24
    DECENTER_UM = 25
    BUBBLE_COUNT = 26
    INCLUSION_COUNT = 27
    SCRATCH_COUNT = 28
    SHAPE_COUNT = 29
    UNKNOWN_COUNT = 30
    COUNT = 32


class Control(IntFlag):
    TRIGGER = 1 << 0
    RESET = 1 << 1
    HALT = 1 << 2


class Status(IntFlag):
    READY = 1 << 0
    BUSY = 1 << 1
    DONE = 1 << 2
    OK = 1 << 3
    NOK = 1 << 4
    ERROR = 1 << 5
    FAULT = 1 << 6
    HALTED = 1 << 7
    TRIGGER_ACK = 1 << 8
    TRIGGER_OVERRUN = 1 << 9
    DEGRADED = 1 << 10


class ResultCode(IntEnum):
    NONE = 0
    OK = 1
    NOK = 2
    FAILED = 3
    ABORTED = 4
    REJECTED = 5


class ErrorCode(IntEnum):
    NONE = 0
    NOT_READY = 1
    UNKNOWN_RECIPE = 2
    NOT_PREPARED = 3
    QUEUE_FULL = 4
    JOB_FAILED = 5
    JOB_ABORTED = 6
    RESET_FAILED = 7
    NO_RECIPE = 8
    INTERNAL = 9


class Optics(IntEnum):
    """HR 22: the last result's lens metrology."""

    NOT_MEASURED = 0
    IN_TOLERANCE = 1
    OUT_OF_TOLERANCE = 2


#: A signed figure register (two's complement int16) without a value.
NO_INT16 = 0x8000
#: An unsigned figure register without a value.
NO_UINT16 = 0xFFFF
_CLASS_REGISTERS = {"bubble": HR.BUBBLE_COUNT, "inclusion": HR.INCLUSION_COUNT,
                    "scratch": HR.SCRATCH_COUNT, "shape": HR.SHAPE_COUNT,
                    "unknown": HR.UNKNOWN_COUNT}


def _int16(v: float, scale: float) -> int:
    """``v · scale`` rounded as a two's complement word, saturating; NaN: :data:`NO_INT16`."""
    if not math.isfinite(v):
        return NO_INT16
    return max(-0x7FFF, min(0x7FFF, round(v * scale))) & 0xFFFF


def figure_registers(content: dict[str, Any] | None) -> dict[int, int]:
    """HR 22–30 of a result's content (:mod:`station.line.figures`; REGISTERS.md)."""
    content = content or {}
    o = figures.optics_figures(content)
    dec = o["decenter_mm"]
    out = {HR.OPTICS: (Optics.NOT_MEASURED if not o["measured"] else Optics.IN_TOLERANCE
                       if o["in_tolerance"] else Optics.OUT_OF_TOLERANCE),
           HR.POWER_CDPT: _int16(o["power_dpt"], 100.0),
           HR.POWER_ERROR_BP: _int16(o["power_error_pct"], 100.0),
           HR.DECENTER_UM: min(round(dec * 1000.0), NO_UINT16 - 1) if math.isfinite(dec)
           else NO_UINT16}
    for cls, n in figures.class_counts(content).items():
        out[_CLASS_REGISTERS[cls]] = min(n, 0xFFFF)
    return {int(k): int(v) for k, v in out.items()}


STATE_CODES = {State.PREOPERATIONAL: 0, State.INITIALIZED: 1, State.READY: 2,
               State.SINGLE_EXECUTION: 3, State.CONTINUOUS_EXECUTION: 4, State.HALTED: 5,
               State.ERROR: 6}

_DONE_GROUP = Status.DONE | Status.OK | Status.NOK | Status.ERROR | Status.DEGRADED


class ModbusHandshake:
    """Trigger / busy / done handshake of one station (start/stop from LineInterfaces)."""

    def __init__(self, station: Any, line: Any) -> None:
        self.station = station
        self.line = line
        self.cfg = station.settings.plc.modbus
        self.hr = [0] * HR.COUNT
        self.flags = Status(0)  # BUSY, DONE group, TRIGGER_ACK, TRIGGER_OVERRUN
        self.job_id: str | None = None
        self._part_no = 0
        self._t_trigger = 0.0
        self._seq = 0
        self._server: GuardedTcpServer | None = None
        #: FC 23 writes held until its read part is known to be valid (per request task)
        self._pending_rw: dict[int, tuple[int, list[int]]] = {}
        self._tasks: set[asyncio.Task] = set()
        self._heartbeat: asyncio.Task | None = None
        self._gone_since: tuple[str, float] | None = None
        self.port: int | None = None
        #: trigger edge → DONE set, seconds, per completed handshake (bench, /metrics)
        self.latencies: list[float] = []

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        device = SimDevice(
            id=self.cfg.unit,
            simdata=(
                [SimData(0, count=16, values=False, datatype=DataType.BITS)],
                [SimData(0, count=16, values=False, datatype=DataType.BITS)],
                [SimData(0, count=int(HR.COUNT), values=0, datatype=DataType.REGISTERS)],
                [SimData(0, count=1, values=0, datatype=DataType.REGISTERS)],
            ),
            action=self._action,
        )
        self._server = GuardedTcpServer(device, address=(self.cfg.host, self.cfg.port),
                                        max_connections=self.cfg.max_connections,
                                        idle_timeout_s=self.cfg.idle_timeout_s)
        await self._server.serve_forever(background=True)
        self.port = getattr(self._server.transport, "sockets")[0].getsockname()[1]  # noqa: B009 (asyncio.Server)
        self._heartbeat = asyncio.create_task(self._beat(), name="plc:heartbeat")
        log.info("PLC handshake on modbus tcp %s:%s unit %s", self.cfg.host, self.port,
                 self.cfg.unit)

    async def stop(self) -> None:
        for t in (self._heartbeat, *self._tasks):
            if t is not None:
                t.cancel()
        await asyncio.gather(*(t for t in (self._heartbeat, *self._tasks) if t is not None),
                             return_exceptions=True)
        self._tasks.clear()
        if self._server is not None:
            server, self._server = self._server, None
            with contextlib.suppress(Exception):
                await server.shutdown()

    async def _beat(self) -> None:
        while True:
            await asyncio.sleep(self.cfg.heartbeat_s)
            self.hr[HR.HEARTBEAT] = (self.hr[HR.HEARTBEAT] + 1) & 0xFFFF
            try:
                await self._recover()
            except Exception:
                log.exception("PLC handshake recovery failed")

    async def _recover(self, grace_s: float = 2.0) -> None:
        """BUSY must end even if the job's ``ResultReady`` was lost (a slow subscriber's
        bounded queue drops the oldest events): a job that left the station's in-flight
        set ``grace_s`` ago without an event is completed from the store."""
        job = self.job_id
        if job is None or job in self.station.in_flight:
            self._gone_since = None
            return
        now = time.monotonic()
        if self._gone_since is None or self._gone_since[0] != job:
            self._gone_since = (job, now)
            return
        if now - self._gone_since[1] < grace_s:
            return
        result = await self.station.result(job)
        if self.job_id != job:  # the event arrived meanwhile
            return
        content = result.get("content") or {}
        log.warning("PLC handshake: no ResultReady seen for job %s; completed from the store",
                    job)
        await self.on_event(Event(0, "ResultReady", {
            "job_id": job, "result_state": result.get("result_state"),
            "verdict": content.get("verdict")}, time.time()), result)

    def _spawn(self, coro) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    # ------------------------------------------------------------------ recipes
    def recipe_numbers(self) -> dict[int, str]:
        """RECIPE_NO → recipe id (the settings' map, else sorted ids numbered from 1)."""
        if self.cfg.recipe_numbers:
            return dict(self.cfg.recipe_numbers)
        return {i + 1: rid for i, rid in enumerate(sorted(self.station.book.recipes))}

    def _number_of(self, rid: str | None) -> int:
        for n, r in self.recipe_numbers().items():
            if r == rid:
                return n
        return 0

    # ------------------------------------------------------------------ registers
    def _status_word(self) -> int:
        sm = self.station.sm
        bits = self.flags
        if sm.state is State.ERROR:
            bits |= Status.FAULT
        if sm.state is State.HALTED:
            bits |= Status.HALTED
        if sm.allowed("run_job") and not bits & Status.BUSY and self.station.ready:
            bits |= Status.READY
        return int(bits)

    def _refresh(self) -> None:
        hr = self.hr
        hr[HR.STATUS] = self._status_word()
        hr[HR.STATE] = STATE_CODES.get(self.station.sm.state, 0xFFFF)
        hr[HR.ACTIVE_RECIPE_NO] = self._number_of(self.line.selected_recipe)
        hr[HR.CONDITION_COUNT] = min(len(self.station.sm.conditions), 0xFFFF)

    async def _action(self, fc: int, start: int, address: int, count: int,
                      registers: list[int], values: list[int] | list[bool] | None
                      ) -> ExcCodes | None:
        """Serve one register access of a request. Every answer matches its effect:

        - FC 3 read, and the read-back that pymodbus does after an FC 6/16 write (the
          response echoes it): from :attr:`hr`;
        - FC 6/16 write: HR 0–9 only (else exception 02 and nothing written);
        - FC 23 read/write: the write is held until pymodbus asks for the read part,
          which it does only when the read range is valid — so an exception means no
          write took effect;
        - anything else (FC 4, 22, coils, discrete inputs): exception 01, no effect.
        """
        if fc in (3, 6, 16, 23) and values is None:  # a read, or a write's read-back
            if fc == 23:
                pending = self._pending_rw.pop(id(asyncio.current_task()), None)
                if pending is not None:
                    self._write(*pending)
            self._refresh()
            off = address - start
            registers[off : off + count] = self.hr[address : address + count]
            return None
        if fc in (6, 16, 23) and values is not None:
            if address + len(values) > HR.PLC_END:
                return ExcCodes.ILLEGAL_ADDRESS
            words = [int(v) & 0xFFFF for v in values]
            if fc == 23:
                self._pending_rw[id(asyncio.current_task())] = (address, words)
                while len(self._pending_rw) > 64:  # requests whose read part was refused
                    self._pending_rw.pop(next(iter(self._pending_rw)))
                return None
            self._write(address, words)
            return None
        return ExcCodes.ILLEGAL_FUNCTION

    def _write(self, address: int, words: list[int]) -> None:
        old = self.hr[HR.CONTROL]
        self.hr[address : address + len(words)] = words
        if address <= HR.CONTROL < address + len(words):
            self._control(old, self.hr[HR.CONTROL])

    # ------------------------------------------------------------------ handshake
    def _control(self, old: int, new: int) -> None:
        rising, falling = Control(new & ~old & 0x7), Control(old & ~new & 0x7)
        if rising & Control.HALT:
            self._spawn(self._halt())
        if rising & Control.RESET:
            self._spawn(self._reset())
        if falling & Control.TRIGGER:
            self.flags &= ~Status.TRIGGER_ACK
            if self.flags & Status.DONE:  # 4-phase: trigger low after done ends the cycle
                self.flags &= ~_DONE_GROUP
        if rising & Control.TRIGGER:
            self._trigger()

    def _trigger(self) -> None:
        if self.flags & Status.BUSY:
            self.flags |= Status.TRIGGER_OVERRUN
            return
        self._t_trigger = time.perf_counter()
        self.flags &= ~(_DONE_GROUP | Status.TRIGGER_OVERRUN)
        self.flags |= Status.BUSY | Status.TRIGGER_ACK
        self.hr[HR.ERROR_CODE] = ErrorCode.NONE
        part_no = (self.hr[HR.PART_ID_HI] << 16) | self.hr[HR.PART_ID_LO]
        self._spawn(self._submit(int(self.hr[HR.RECIPE_NO]), part_no))

    async def _submit(self, recipe_no: int, part_no: int) -> None:
        self._part_no = part_no
        try:
            if recipe_no:
                rid = self.recipe_numbers().get(recipe_no)
                if rid is None or rid not in self.station.book.recipes:
                    return self._done(ResultCode.REJECTED, ErrorCode.UNKNOWN_RECIPE, 0)
                if rid != self.line.selected_recipe:
                    await self.line.select(rid)
            rid = self.line.selected_recipe
            if rid is None:
                return self._done(ResultCode.REJECTED, ErrorCode.NO_RECIPE, 0)
            part_id = str(part_no) if part_no else f"plc-{self._seq + 1}"
            self.job_id, _ = await self.station.submit(
                {"part_id": part_id, "recipe_id": rid}, idempotency_key=None, who="line:plc")
        except StationError as exc:
            code = (ErrorCode.NOT_READY if isinstance(exc, StateError) else
                    ErrorCode.UNKNOWN_RECIPE if isinstance(exc, NotFoundError) else
                    ErrorCode.QUEUE_FULL if isinstance(exc, QueueFullError) else
                    ErrorCode.NOT_PREPARED if isinstance(exc, ConflictError) else
                    ErrorCode.INTERNAL)
            log.info("PLC trigger refused: %s", exc)
            self._done(ResultCode.REJECTED, code, 0)
        except Exception:
            log.exception("PLC trigger failed")
            self._done(ResultCode.REJECTED, ErrorCode.INTERNAL, 0)

    def _done(self, result: ResultCode, error: ErrorCode, defects: int,
              degraded: bool = False, content: dict[str, Any] | None = None) -> None:
        """Publish one handshake result: registers first, then DONE (a PLC reading DONE
        always reads the matching result); ``degraded``: a NOK for a degraded acquisition
        (STATUS bit 10 with NOK); ``content``: the result's, for HR 22–30."""
        hr = self.hr
        for address, word in figure_registers(content).items():
            hr[address] = word
        self._seq = self._seq % 0xFFFF + 1  # 1..65535, 0 = no result since start
        hr[HR.RESULT_SEQ] = self._seq
        hr[HR.DEFECT_COUNT] = min(defects, 0xFFFF)
        hr[HR.RESULT_CODE] = result
        hr[HR.ERROR_CODE] = error
        hr[HR.RESULT_PART_ID_HI] = (self._part_no >> 16) & 0xFFFF
        hr[HR.RESULT_PART_ID_LO] = self._part_no & 0xFFFF
        dt = time.perf_counter() - self._t_trigger
        hr[HR.CYCLE_MS] = min(round(dt * 1000), 0xFFFF)
        self.latencies.append(dt)
        del self.latencies[:-10_000]
        verdict = {ResultCode.OK: Status.OK, ResultCode.NOK: Status.NOK}.get(result,
                                                                            Status.ERROR)
        if degraded and result == ResultCode.NOK:
            verdict |= Status.DEGRADED
        self.flags = (self.flags & ~(_DONE_GROUP | Status.BUSY)) | Status.DONE | verdict
        if not self.hr[HR.CONTROL] & Control.TRIGGER:
            self.flags &= ~Status.TRIGGER_ACK
        self.job_id = None

    async def _halt(self) -> None:
        with contextlib.suppress(StationError):
            await self.station.halt("line:plc")

    async def _reset(self) -> None:
        """RESET edge: clear the handshake (not a job in flight) and reset the station."""
        self.flags &= ~(_DONE_GROUP | Status.TRIGGER_OVERRUN)
        self.hr[HR.ERROR_CODE] = ErrorCode.NONE
        if self.station.sm.allowed("reset"):
            try:
                await self.station.reset("line:plc")
            except StationError as exc:
                log.info("PLC reset failed: %s", exc)
                self.hr[HR.ERROR_CODE] = ErrorCode.RESET_FAILED

    # ------------------------------------------------------------------ bus
    async def on_selected(self, recipe_id: str | None) -> None:
        self.hr[HR.ACTIVE_RECIPE_NO] = self._number_of(recipe_id)

    async def on_event(self, event: Event, result: dict[str, Any] | None) -> None:
        if event.type != "ResultReady" or event.data.get("job_id") != self.job_id:
            return
        state = event.data.get("result_state")
        content = (result or {}).get("content") or {}
        defects = len(content.get("defects") or [])
        verdict = event.data.get("verdict")
        if state == "Completed" and verdict in ("OK", "NOK"):
            quality = content.get("acquisition_quality") or {}
            self._done(ResultCode.OK if verdict == "OK" else ResultCode.NOK, ErrorCode.NONE,
                       defects, bool(quality.get("degraded")), content)
        elif state == "Aborted":
            self._done(ResultCode.ABORTED, ErrorCode.JOB_ABORTED, 0)
        else:
            self._done(ResultCode.FAILED, ErrorCode.JOB_FAILED, 0)

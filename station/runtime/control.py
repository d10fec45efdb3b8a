"""The system as a whole: its state (OPC 40100), halt, reset, abort, continuous mode,
conditions and the audit log.

:class:`ControlService` is what ``/api/v1/system``, OPC UA's state methods and the PLC
handshake call; every action checks the state machine first (409 with the reason).
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

from drivers.errors import StationError
from station.errors import ConflictError
from station.inspection.recipes import RecipeBook
from station.runtime.jobs import JobService
from station.runtime.rig import Rig
from station.runtime.teach import TeachService
from station.settings import Settings
from station.state import State, StateMachine
from station.store import Store

__all__ = ["ControlService"]


class ControlService:
    """System state and the actions on it."""

    def __init__(self, settings: Settings, sm: StateMachine, store: Store, book: RecipeBook,
                 rig: Rig, jobs: JobService, teach: TeachService) -> None:
        self.settings, self.sm, self.store, self.book = settings, sm, store, book
        self.rig, self.jobs, self.teach = rig, jobs, teach
        self.started_at = time.time()
        self._continuous: asyncio.Task | None = None
        rig.on_fault.append(self._stop_continuous)
        self.storage: Any = None  # the station's StorageWatch (its /system "storage")

    def system(self) -> dict[str, Any]:
        """State, active conditions, allowed actions, devices, queue."""
        return {
            **self.sm.snapshot(),
            "mode": self.settings.mode,
            "ready": self.rig.ready,
            "devices": sorted(self.rig.devices),
            "queue": {"depth": self.jobs.queue.qsize(), "size": self.settings.jobs.queue_size},
            "in_flight": dict(self.jobs.in_flight),
            "uptime_s": round(time.time() - self.started_at, 3),
            "simulator": self.rig.fixture.describe(),
            **({"storage": self.storage.snapshot()} if self.storage is not None else {}),
        }

    async def halt(self, who: str) -> None:
        """Stop everything and make the devices safe (laser off); pending jobs are aborted."""
        self.sm.require("halt")
        self._stop_continuous()
        old = self.sm.state.value
        # Halted first: an acquisition the stop below interrupts then ends as Aborted,
        # not as a device fault.
        self.sm.to(State.HALTED, f"halted by {who}")
        self.cancel_work()  # the acquiring and the processing job stop their threads
        await self.rig.make_safe()
        await self.jobs.abort_queued("station halted")
        await asyncio.to_thread(self.store.audit, who, "system.halt", "system", old,
                                State.HALTED.value)

    async def reset(self, who: str) -> None:
        """Leave Error/Halted: reconnect faulted devices; stay in Error while one still fails."""
        self.sm.require("reset")
        still = await self.rig.reconnect_faulted()
        await asyncio.to_thread(self.store.audit, who, "system.reset", "system",
                                self.sm.state.value, None)
        if still:
            kind, exc = still[0]
            raise ConflictError(f"reset failed: {kind} still faulted: {exc}", device=kind,
                                hint="fix the device, then reset again")
        self.sm.to(self._idle_state(), f"reset by {who}")

    async def abort(self, who: str) -> int:
        """OPC 40100 Abort: continuous mode ends and queued jobs end ``Aborted``; the part
        being acquired or processed is finished. Returns how many jobs were aborted."""
        self.sm.require("abort")
        n = self.jobs.queue.qsize()
        await self._end_continuous()
        await self.jobs.abort_queued(f"aborted by {who}")
        if self.sm.state is State.CONTINUOUS_EXECUTION:
            self._leave_continuous(f"aborted by {who}")
        return n

    def cancel_work(self) -> None:
        """Every job in flight and the running prepare stop their threads."""
        self.teach.cancel()
        self.jobs.cancel_work()

    # ------------------------------------------------------------------ continuous mode
    async def start_continuous(self, recipe_id: str, part_prefix: str, who: str) -> None:
        """Enter ContinuousExecution: inspect parts back to back with ``recipe_id``."""
        self.sm.require("start_continuous")
        if not self.book.is_prepared(recipe_id):
            raise ConflictError(f"recipe {recipe_id!r} is not prepared", device="recipes")
        self.sm.to(State.CONTINUOUS_EXECUTION, f"continuous {recipe_id} by {who}")
        self._continuous = asyncio.create_task(self._continuous_loop(recipe_id, part_prefix),
                                               name="station:continuous")

    async def stop_continuous(self, who: str) -> None:
        self.sm.require("stop_continuous")
        await self._end_continuous()
        self._leave_continuous(f"continuous stopped by {who}")

    async def _continuous_loop(self, recipe_id: str, prefix: str) -> None:
        n = 0
        while self.sm.state is State.CONTINUOUS_EXECUTION:
            if self.jobs.queue.full():
                await asyncio.sleep(0.05)
                continue
            n += 1
            try:
                await self.jobs.submit({"part_id": f"{prefix}-{n}", "recipe_id": recipe_id},
                                       idempotency_key=None, who="continuous")
            except StationError:
                await asyncio.sleep(0.1)
            await asyncio.sleep(0)

    def _stop_continuous(self) -> None:
        if self._continuous is not None:
            self._continuous.cancel()
            self._continuous = None

    async def _end_continuous(self) -> None:
        task = self._continuous
        self._stop_continuous()
        if task is not None:
            await asyncio.gather(task, return_exceptions=True)

    def _leave_continuous(self, why: str) -> None:
        self.sm.to(State.SINGLE_EXECUTION if self.jobs.in_flight else self._idle_state(), why)

    def _idle_state(self) -> State:
        return self.sm.idle_state(any_prepared=self.book.any_prepared())

    def tasks(self) -> list[asyncio.Task]:
        """The background task to end when the station stops."""
        return [self._continuous] if self._continuous is not None else []

    # ------------------------------------------------------------------ records
    async def conditions(self, *, active: bool, limit: int) -> list[dict[str, Any]]:
        return await asyncio.to_thread(self.store.list_conditions, active_only=active,
                                       limit=limit)

    async def audit_log(self, *, target: str | None, limit: int) -> list[dict[str, Any]]:
        """Who changed what, with old and new values (newest first)."""
        return await asyncio.to_thread(self.store.list_audit, limit=limit, target=target)

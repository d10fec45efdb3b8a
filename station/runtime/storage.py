"""A full disk as a station condition: raised by the write that failed, cleared by itself.

The results store calls :meth:`StorageWatch.full` when a write fails for space (from a
worker thread, before the write raises its 507). On the event loop the watch then enters
Error with the condition ``storage_full`` ("storage full: N MB free", device ``store``) —
the state the PLC's FAULT bit and OPC UA's state show — stops continuous mode (the
fault hooks of the rig) and publishes ``ConditionRaised``. While the condition holds,
REST requests the state refuses answer 507 with that text, not 409
(``station.api.errors``; the PLC keeps NOT_READY, OPC UA BadInvalidState).

Every ``store.free_space_check_s`` the watch looks at the free space: below
``store.free_space_warn_mb`` it warns once (log and ``StorageLow``) before the disk is
full; once a full disk has ``store.free_space_resume_mb`` free again it tries one small
write, and when that succeeds clears the condition (stored in the condition history,
``ConditionCleared`` published), returns to Ready or Initialized if no other
condition holds, and stores the results of jobs that ended while the disk was full
(kept in memory meanwhile, :meth:`~station.runtime.jobs.JobService.store_unsaved`).

Design choice: recovery needs no operator — a disk freed by retention or by hand brings
the line back as a reconnected device would after a reset.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable
from typing import Any

from station.settings import Settings
from station.state import State, StateMachine
from station.store import Store, space

__all__ = ["StorageWatch"]

log = logging.getLogger("station.storage")


class StorageWatch:
    """Free space of ``var/``: the ``storage_full`` condition and the low-space warning."""

    def __init__(self, settings: Settings, sm: StateMachine, store: Store,
                 publish: Callable[..., Any], *, idle_state: Callable[[], State],
                 on_fault: list[Callable[[], None]] | None = None,
                 on_recover: list[Callable[[], Awaitable[None]]] | None = None) -> None:
        self.cfg = settings.store
        self.sm, self.store, self._publish = sm, store, publish
        self._idle_state = idle_state
        self._on_fault = on_fault if on_fault is not None else []
        self._on_recover = on_recover if on_recover is not None else []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Task | None = None
        self._since: float | None = None
        self.low = False
        self.last_free_mb: float | None = None
        store.on_full = self.full
        store.full_retry_after_s = max(1, round(self.cfg.free_space_check_s))

    @property
    def active(self) -> bool:
        return any(c.code == space.CONDITION_CODE for c in self.sm.conditions)

    def refusal(self) -> space.StorageFullError | None:
        """The 507 for a request the state refuses while the disk is full, else None."""
        for c in self.sm.conditions:
            if c.code == space.CONDITION_CODE:
                return space.StorageFullError.from_condition(c.text)
        return None

    def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._task = self._loop.create_task(self._watch(), name="station:storage")

    def tasks(self) -> list[asyncio.Task]:
        return [self._task] if self._task is not None else []

    def snapshot(self) -> dict[str, Any]:
        """``/system``'s ``storage``: free MiB, the warning threshold, ok / low / full."""
        state = "full" if self.active else "low" if self.low else "ok"
        return {"state": state, "free_mb": self.last_free_mb,
                "warn_mb": self.cfg.free_space_warn_mb}

    # ------------------------------------------------------------------ a write failed
    def full(self, free_mb: float) -> None:
        """A write failed for space (any thread): the condition, on the loop."""
        self.last_free_mb = free_mb
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is loop:
            self._raise(free_mb)
        else:
            loop.call_soon_threadsafe(self._raise, free_mb)

    def _raise(self, free_mb: float) -> None:
        if self.active:
            return
        text = f"storage full: {free_mb:.0f} MB free"
        self._since = time.time()
        log.error("%s on the volume of %s; writes answer 507 until space is back",
                  text, self.store.var_dir)
        for hook in self._on_fault:
            hook()
        self.sm.fault(space.CONDITION_CODE, text, "store")
        self._publish("ConditionRaised", code=space.CONDITION_CODE, text=text, device="store")

    # ------------------------------------------------------------------ the watch
    async def _watch(self) -> None:
        while True:
            try:
                await self.check()
            except Exception:  # the watch goes on; the next look may succeed
                log.exception("storage check failed")
            await asyncio.sleep(self.cfg.free_space_check_s)

    async def check(self) -> None:
        """One look at the free space: warn, or recover from a full disk."""
        free = await asyncio.to_thread(self.store.free_space)
        self.last_free_mb = free
        warn = self.cfg.free_space_warn_mb
        if free < warn and not self.low:
            self.low = True
            log.warning("storage low: %.0f MB free on the volume of %s (warning below %.0f MB)",
                        free, self.store.var_dir, warn)
            self._publish("StorageLow", free_mb=round(free, 1), warn_mb=warn)
        elif free >= warn * 1.05 + 1:  # a margin, so the warning does not flap
            self.low = False
        if self.active and free >= self.cfg.free_space_resume_mb:
            try:
                await asyncio.to_thread(self.store.probe)
            except space.StorageFullError:
                return  # still full (the free space is not where the database writes)
            cond = self._recover(free)
            await asyncio.to_thread(self._record, cond.text, self._since or cond.since)
            for hook in self._on_recover:  # the results a full disk held back
                await hook()

    def _recover(self, free: float) -> Any:
        cond = next(c for c in self.sm.conditions if c.code == space.CONDITION_CODE)
        self.sm.conditions = [c for c in self.sm.conditions if c is not cond]
        log.warning("storage: %.0f MB free again; the condition %r is cleared", free, cond.text)
        if self.sm.state is State.ERROR and not self.sm.conditions:
            self.sm.to(self._idle_state(), f"store: {free:.0f} MB free again")
        self._publish("ConditionCleared", code=cond.code, text=cond.text, device="store")
        return cond

    def _record(self, text: str, since: float) -> None:
        # the history row, written now that it can be (it could not be while full)
        try:
            self.store.raise_condition(space.CONDITION_CODE, text, "store", raised_at=since,
                                       cleared_at=time.time())
        except Exception:  # history only; the station goes on
            log.exception("could not record the storage condition")

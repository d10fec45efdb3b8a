"""The running station: the services of :mod:`station.runtime`, wired and started as one.

:class:`Station` is created by the app factory's lifespan (never at import) and owns
every resource and background task, so a test can run two stations side by side and
shutdown is one ``await station.stop()``. It only wires and sequences; the work is in
the services (``docs/design.md``, "Station services"):

==============  ==========================================================
``rig``         devices, fixture, readiness, make-safe, faults (:mod:`.rig`)
``jobs``        submit, queue, jobs in flight, their end (:mod:`.jobs`)
``stages``      the acquire → process pipeline (:mod:`.stages`)
``results``     results, artifacts, retention (:mod:`.results`)
``teach``       recipes, prepare/unprepare (:mod:`.teach`)
``control``     state, halt/reset/abort, continuous mode (:mod:`.control`)
``calibration`` the LFG calibration (:mod:`.calibration`)
``access``      tokens and the authenticator (:mod:`.access`)
``replays``     re-judging archived acquisitions (:mod:`.replays`)
``notifier``    events and webhooks (:mod:`.notify`); ``metrics`` (:mod:`.metrics`)
==============  ==========================================================
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from typing import Any

from station.events import EventBus
from station.fixtures import Fixture
from station.inspection.recipes import RecipeBook
from station.runtime.access import AccessService
from station.runtime.calibration import CalibrationService
from station.runtime.control import ControlService
from station.runtime.jobs import Job, JobService
from station.runtime.metrics import Metrics
from station.runtime.notify import Notifier
from station.runtime.replays import ReplayService
from station.runtime.results import ResultService
from station.runtime.rig import Rig
from station.runtime.stages import Stages
from station.runtime.storage import StorageWatch
from station.runtime.teach import TeachService
from station.settings import Settings
from station.state import State, StateMachine
from station.store import Store

__all__ = ["Station"]

log = logging.getLogger("station")


class Station:
    """Everything the daemon runs. ``await start()`` / ``await stop()``.

    Parameters
    ----------
    settings : Settings
    devices : dict, optional
        Pre-connected drivers by kind (mock-tier tests); by default built from the
        settings (hardware) or the simulator bench.
    bench : SimBench, optional
        A bench to use instead of creating one in simulator mode.
    fixture : Fixture, optional
        The part handling (:mod:`station.fixtures`); by default the simulator bench in
        simulator mode and the operator/PLC (:class:`~station.fixtures.LineFixture`) on
        hardware.
    http_transport : httpx transport, optional
        For webhooks (tests inject a mock transport).
    """

    def __init__(
        self, settings: Settings, *, devices: dict[str, Any] | None = None, bench: Any = None,
        http_transport: Any = None, sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
        fixture: Fixture | None = None,
    ) -> None:
        self.settings = settings
        self.events = EventBus(wait_for_store=True)  # ids continue from the results DB
        self.sm = StateMachine(self._state_changed)
        self.store = Store(settings.var_dir)
        self.book = RecipeBook(self.store, settings.recipes_dir)
        self.notifier = Notifier(settings, self.events, self.store,
                                 http_transport=http_transport, sleep=sleep)
        queue: asyncio.Queue[Job] = asyncio.Queue(settings.jobs.queue_size)
        self.metrics = Metrics(self.sm, queue, self.notifier.webhooks)
        self.rig = Rig(settings, self.sm, self.store, self.metrics, self.notifier.publish,
                       devices=devices, bench=bench, fixture=fixture)
        self.jobs = JobService(settings, self.sm, self.store, self.book, self.rig,
                               self.metrics, self.notifier, queue)
        self.results = ResultService(settings, self.store, self.jobs.in_flight)
        self.stages = Stages(settings, self.sm, self.book, self.rig, self.jobs, self.results,
                             self.metrics, self.notifier)
        self.teach = TeachService(self.sm, self.store, self.book, self.rig, self.jobs,
                                  self.notifier)
        self.control = ControlService(settings, self.sm, self.store, self.book, self.rig,
                                      self.jobs, self.teach)
        self.calibration = CalibrationService(settings, self.sm, self.store, self.rig,
                                              self.jobs, self.notifier)
        self.access = AccessService(settings, self.store)
        self.replays = ReplayService(settings, self.store)
        self.storage = StorageWatch(
            settings, self.sm, self.store, self.notifier.publish, on_fault=self.rig.on_fault,
            on_recover=[self.jobs.store_unsaved],
            idle_state=lambda: self.sm.idle_state(any_prepared=self.book.any_prepared()))
        self.control.storage = self.storage
        self._loops: list[asyncio.Task] = []
        # The calls OPC UA, the PLC handshake, the CLI, benches and tests make on the
        # station, answered by the service that owns each.
        self.publish, self.begin_close = self.notifier.publish, self.notifier.begin_close
        self.closing = self.notifier.closing  # set when the station begins to stop
        self.webhooks, self.queue = self.notifier.webhooks, queue
        self.in_flight = self.jobs.in_flight
        self.submit, self.wait_idle = self.jobs.submit, self.jobs.wait_idle
        self.result, self.place_part = self.results.get, self.rig.place_part
        self.prepare, self.unprepare = self.teach.prepare, self.teach.unprepare
        self.continue_teach = self.teach.continue_teach
        self.system, self.halt = self.control.system, self.control.halt
        self.reset, self.abort = self.control.reset, self.control.abort
        self.start_continuous = self.control.start_continuous
        self.stop_continuous = self.control.stop_continuous
        self.context, self.exclusive = self.rig.context, self.rig.exclusive
        self.device_fault = self.rig.fault

    # Replaced while the station starts (the drivers and the readiness are the rig's).
    devices = property(lambda self: self.rig.devices)
    fixture = property(lambda self: self.rig.fixture)
    bench = property(lambda self: self.rig.bench)
    ready = property(lambda self: self.rig.ready)
    ready_reason = property(lambda self: self.rig.ready_reason)
    warming = property(lambda self: self.rig.warming)
    authenticator = property(lambda self: self.access.authenticator)
    auth = property(lambda self: self.access.auth)  # None before start
    started_at = property(lambda self: self.control.started_at)

    def _state_changed(self, old: State, new: State, why: str) -> None:
        self.notifier.publish("StateChanged", old=old.value, new=new.value, reason=why)

    async def start(self) -> None:
        await asyncio.to_thread(self.store.open)
        for job_id in self.store.aborted_at_open:
            log.warning("job %s was in flight at the last stop; marked Aborted", job_id)
        # Event ids continue above every id used before (a crash leaves a gap); the
        # ResultReady of the jobs just aborted is in the history and the outbox already.
        self.events.use_store(self.store)  # on the loop: two small queries
        self.storage.start()  # a write that fails for space is a condition from now on
        self.access.start()
        await asyncio.to_thread(self.book.load)
        await self.results.apply_retention()
        self.notifier.start()
        await self.rig.start(warm=self.settings.warm_kernels, then=self._start_loops)

    def _start_loops(self) -> None:
        self._loops = [
            asyncio.create_task(self.stages.acquire_loop(), name="station:acquire"),
            asyncio.create_task(self.stages.process_loop(), name="station:process"),
            asyncio.create_task(self.results.housekeeping(), name="station:retention"),
        ]
        if self.sm.conditions:
            c = self.sm.conditions[0]
            self.sm.to(State.ERROR, f"{c.device}: {c.text}")
        else:
            self.sm.initialized(any_prepared=self.book.any_prepared())

    async def stop(self) -> None:
        # Work in threads ends at its next check (renders, processing): the process can
        # exit within seconds even while a large acquisition is being rendered.
        self.rig.interrupt()
        self.control.cancel_work()
        self.begin_close()
        await self.rig.stop_bring_up()
        tasks = [*self._loops, *self.control.tasks(), *self.teach.tasks(),
                 *self.calibration.tasks(), *self.storage.tasks(), *self.replays.tasks()]
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        self._loops = []
        # Jobs cut off by a clean stop end now, with the reason and their ResultReady.
        await self.jobs.abort_in_flight("station stopped while the job was in flight")
        await self.rig.close()  # laser off and displays dark first
        # Drain the webhook outbox for a bounded time; what is left goes after the next start.
        await self.notifier.close()
        await asyncio.to_thread(self.store.close)

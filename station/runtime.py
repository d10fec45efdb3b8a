"""The running station: devices, state machine, recipes, jobs, store, events — one object.

:class:`Station` is created by the app factory's lifespan (never at import) and
owns every resource and background task, so a test can run two stations side
by side and shutdown is one ``await station.stop()``.

Jobs run as a two-stage pipeline so acquiring the next part overlaps processing
the current one — the devices are the bottleneck of a line, the CPU should
never make them wait::

    submit ─▶ [queue, bounded] ─▶ acquire (devices, one at a time)
                                     │ AcquisitionDone
                                     ▼
                          [hand-over, 1 slot] ─▶ process + decide (thread) ─▶ persist ─▶ ResultReady

A device error during acquisition fails the job with its reason, records a
condition and puts the station into Error; queued jobs are then aborted (their
parts were never measured) and ``reset`` reconnects the faulted devices and
clears the conditions once they answer again.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import json
import logging
import threading
import time
import uuid
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.base import DeviceSet, DevicesNotConnectedError
from drivers.errors import DeviceError, StationError
from pipeline import cancel
from station import archive, artifacts, budget
from station.auth import Authenticator
from station.decide import decide
from station.durable import endpoint_keys, public_url
from station.errors import (
    ConflictError,
    IdempotencyError,
    InvalidRequestError,
    NotFoundError,
    QueueFullError,
    TeachError,
)
from station.events import EventBus
from station.fixtures import Fixture, LineFixture, SimFixture
from station.methods import MethodContext, get_method
from station.recipes import Recipe, RecipeBook
from station.settings import Settings
from station.state import State, StateMachine
from station.store import Store
from station.webhooks import WebhookSender

__all__ = ["Job", "Station", "process_and_decide", "run_inspection", "teach_recipe"]

log = logging.getLogger("station")


@dataclass
class Job:
    job_id: str
    part_id: str
    recipe: Recipe
    meas_id: str | None
    created_at: float
    scene: Any = None  # simulator: the part placed when the job was triggered
    timings_s: dict[str, float] = field(default_factory=dict)


class Metrics:
    """Counters and histograms for ``/metrics`` (Prometheus text format)."""

    BUCKETS = (0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120)

    def __init__(self) -> None:
        self.jobs: dict[str, int] = {}
        self.verdicts: dict[str, int] = {}
        self.device_errors: dict[tuple[str, str], int] = {}
        self.cycle: dict[str, list[float]] = {}

    def observe(self, stage: str, seconds: float) -> None:
        self.cycle.setdefault(stage, []).append(seconds)
        if len(self.cycle[stage]) > 10_000:
            del self.cycle[stage][:5_000]

    def render(self, station: Station) -> str:
        lines = [
            "# HELP station_state Current OPC 40100 system state (1 = current).",
            "# TYPE station_state gauge",
        ]
        for s in State:
            lines.append(f'station_state{{state="{s.value}"}} {int(station.sm.state is s)}')
        lines += ["# HELP station_jobs_total Jobs by final result state.",
                  "# TYPE station_jobs_total counter"]
        for k, v in sorted(self.jobs.items()):
            lines.append(f'station_jobs_total{{result_state="{k}"}} {v}')
        lines += ["# HELP station_verdicts_total Completed jobs by verdict.",
                  "# TYPE station_verdicts_total counter"]
        for k, v in sorted(self.verdicts.items()):
            lines.append(f'station_verdicts_total{{verdict="{k}"}} {v}')
        lines += ["# HELP station_device_errors_total Device errors by device and code.",
                  "# TYPE station_device_errors_total counter"]
        for (dev, code), v in sorted(self.device_errors.items()):
            lines.append(f'station_device_errors_total{{device="{dev}",code="{code}"}} {v}')
        lines += ["# HELP station_queue_depth Jobs waiting for acquisition.",
                  "# TYPE station_queue_depth gauge",
                  f"station_queue_depth {station.queue.qsize()}",
                  "# HELP station_webhook_deliveries_total Webhook deliveries since start "
                  "(delivered, or dead: given up; GET /api/v1/webhooks/deliveries).",
                  "# TYPE station_webhook_deliveries_total counter",
                  *(f'station_webhook_deliveries_total{{endpoint="{public_url(w.key)}",'
                    f'result="{r}"}} {n}'
                    for w in station.webhooks
                    for r, n in (("delivered", w.delivered), ("dead", w.failed))),
                  "# HELP station_cycle_seconds Per-job stage durations.",
                  "# TYPE station_cycle_seconds histogram"]
        for stage, values in sorted(self.cycle.items()):
            arr = np.asarray(values)
            for b in self.BUCKETS:
                lines.append(
                    f'station_cycle_seconds_bucket{{stage="{stage}",le="{b}"}} '
                    f"{int((arr <= b).sum())}"
                )
            lines.append(f'station_cycle_seconds_bucket{{stage="{stage}",le="+Inf"}} {arr.size}')
            lines.append(f'station_cycle_seconds_sum{{stage="{stage}"}} {float(arr.sum()):.6f}')
            lines.append(f'station_cycle_seconds_count{{stage="{stage}"}} {arr.size}')
        return "\n".join(lines) + "\n"


async def run_inspection(
    ctx: MethodContext, recipe: Recipe, taught: dict[str, Any]
) -> tuple[Any, Any, Any, dict[str, float]]:
    """Acquire → process → decide one part: the path the daemon and ``station inspect`` share.

    Returns ``(acquisition, processed, decision, timings_s)``.
    """
    method = get_method(recipe.method)
    ctx.taught = taught
    t0 = time.perf_counter()
    acq = await method.acquire(ctx, recipe)
    t1 = time.perf_counter()
    processed, decision = await asyncio.to_thread(process_and_decide, method, acq, taught, recipe)
    t2 = time.perf_counter()
    timings = {
        "acquisition": acq.timings_s.get("acquisition", t1 - t0),
        "transfer": acq.timings_s.get("transfer", 0.0),
        "processing": t2 - t1,
    }
    return acq, processed, decision, timings


async def teach_recipe(ctx: MethodContext, recipe: Recipe, progress) -> dict[str, np.ndarray]:
    """Prepare ``recipe``: the method's own teach, then good-part statistics for ``sigma``.

    The path the daemon's ``prepare`` and ``station inspect`` share.
    """
    method = get_method(recipe.method)
    taught: dict[str, np.ndarray] = {}
    ctx.taught = taught
    if method.needs_teach:
        taught.update(await method.teach(ctx, recipe, progress))
    if recipe.threshold.strategy == "sigma":
        taught.update(await _teach_statistics(ctx, method, recipe, taught, progress))
    taught.setdefault("_prepared_at", np.asarray(time.time()))
    return taught


async def _teach_statistics(ctx, method, recipe, taught, progress) -> dict[str, np.ndarray]:
    """Per-pixel mean, σ and maximum of the score over the recipe's defect-free teach parts,
    registered to the first (:class:`station.registration.TeachLot`)."""
    from station.registration import TeachLot

    parts = list(recipe.teach.parts) or [recipe.teach.reference]
    n = recipe.teach.n_parts or len(parts)
    if n < 2:
        raise TeachError(f"threshold 'sigma' needs at least 2 good parts, recipe gives {n}",
                         device="recipes", hint="set teach.n_parts / teach.parts")
    lot = TeachLot(recipe)
    for i in range(n):
        await progress(i, n, f"good part {i + 1} of {n}")
        await ctx.present_part(parts[i % len(parts)], f"good part {i + 1} of {n}")
        acq = await method.acquire(ctx, recipe)
        processed = await asyncio.to_thread(method.process, acq, taught, recipe)
        try:
            lot.add(processed)
        except ValueError as exc:
            raise TeachError(str(exc), device="recipes") from exc
    await progress(n, n, "statistics done")
    return lot.taught()


def process_and_decide(method, acq, taught, recipe):
    """``method.process`` then the common decide step (blocking; run it in a thread)."""
    cancel.check("processing")
    processed = method.process(acq, taught, recipe)
    cancel.check("processing")
    return processed, decide(processed, recipe, taught)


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
        self.metrics = Metrics()
        self.devices = DeviceSet(devices or {})
        self._given_devices = devices is not None
        self.fixture: Fixture = fixture or self._default_fixture(bench)
        self.auth: Authenticator | None = None
        self.queue: asyncio.Queue[Job] = asyncio.Queue(settings.jobs.queue_size)
        self._handover: asyncio.Queue[tuple[Job, Any, float]] = asyncio.Queue(1)
        self._ahead = asyncio.Semaphore(1)
        self._tasks: list[asyncio.Task] = []
        self._teach_task: asyncio.Task | None = None
        self._acquire_lock = asyncio.Lock()
        self.in_flight: dict[str, str] = {}  # job_id -> stage
        self._submit_lock = asyncio.Lock()
        self._idle = asyncio.Event()
        self._idle.set()
        keys = endpoint_keys([str(w.url) for w in settings.webhooks])
        self.webhooks = [WebhookSender(w, store=self.store, key=k, transport=http_transport,
                                       sleep=sleep)
                         for w, k in zip(settings.webhooks, keys, strict=True)]
        self.store.result_endpoints = [w.key for w in self.webhooks if w.wants("ResultReady")]
        self._background: set[asyncio.Task] = set()  # durable events being written
        self.ready = False
        self.ready_reason = "starting"
        #: True while the kernels warm up in the background (``/ready``: 503 warming).
        self.warming = False
        self._bring_up_task: asyncio.Task | None = None
        #: Cancellation tokens (:mod:`pipeline.cancel`) of the jobs in flight; set on a
        #: timeout, a halt or a stop, they end the job's renders and processing threads.
        self._tokens: dict[str, threading.Event] = {}
        self._stop_token = threading.Event()  # start-up work (the bench's first render)
        self._teach_token = threading.Event()  # the running prepare's renders
        #: Set when the station begins to stop: event streams end so the server can drain.
        self.closing = asyncio.Event()
        self.started_at = time.time()
        self._continuous: asyncio.Task | None = None

    # ------------------------------------------------------------------ lifecycle
    def _default_fixture(self, bench: Any) -> Fixture:
        s = self.settings
        if bench:
            return SimFixture(bench, require_parts=True)
        if s.mode == "simulator" and not self._given_devices:
            from sim.bench import SimBench
            from sim.process import ProcessBench

            # process: the wired simulators in a child process (sim/process.py).
            bench_cls = ProcessBench if s.simulator.process else SimBench
            bench = bench_cls(scenes_dir=s.scenes_dir, seed=s.simulator.seed,
                              devices=s.simulator.devices,
                              scanner_transport=s.simulator.scanner_transport)
            bench.names_only = True  # scenes from the API: names in scenes_dir, never paths
            return SimFixture(bench, own=True, require_parts=True,
                              on_start=lambda b: _arm_sim_faults(b, s.simulator.faults))
        return LineFixture(publish=lambda type_, **data: self._publish(type_, **data))

    @property
    def bench(self) -> Any:
        """The simulator bench (tests, the evaluation), ``None`` on a line. Production
        code goes through :attr:`fixture`."""
        return getattr(self.fixture, "bench", None)

    def publish(self, type_: str, **data: Any) -> None:
        """Publish an event to the bus and the webhooks (for routes and services)."""
        self._publish(type_, **data)

    def exclusive(self) -> contextlib.AbstractAsyncContextManager[Any]:
        """``async with station.exclusive():`` — the devices, with no acquisition or
        teaching running meanwhile (what a calibration needs)."""
        return self._acquire_lock

    @property
    def authenticator(self) -> Authenticator:
        """The token checker, set by ``start`` (the API serves only after it)."""
        if self.auth is None:
            raise StationError("the station has not started yet", device="station",
                               code="not_ready", hint="retry when /ready answers 200")
        return self.auth

    def adopt_task(self, task: asyncio.Task) -> None:
        """Have ``task`` cancelled and awaited when the station stops (a calibration, ...)."""
        self._tasks[:] = [t for t in self._tasks
                          if not (t.done() and t.get_name() == task.get_name())]
        self._tasks.append(task)

    def _state_changed(self, old: State, new: State, why: str) -> None:
        self._publish("StateChanged", old=old.value, new=new.value, reason=why)

    def _publish(self, type_: str, **data: Any) -> None:
        """Publish an event; one a webhook subscribes to is persisted to the outbox first."""
        keys = tuple(w.key for w in self.webhooks if w.wants(type_))
        if not keys or not self.store.is_open:
            self.events.publish(type_, **data)
            return
        event = self.events.allocate(type_, **data)
        task = asyncio.get_running_loop().create_task(self._persist_event(event, keys))
        self._background.add(task)
        task.add_done_callback(self._background.discard)

    async def _persist_event(self, event: Any, keys: tuple[str, ...]) -> None:
        try:
            await asyncio.to_thread(self.store.persist_event, event, keys)
        except Exception:
            log.exception("could not queue event %s for the webhooks", event.id)
        finally:
            self.events.commit(event)
        self._notify_webhooks(keys)

    def _notify_webhooks(self, keys: Any) -> None:
        for w in self.webhooks:
            if w.key in keys:
                w.notify()

    async def start(self) -> None:
        s = self.settings
        await asyncio.to_thread(self.store.open)
        for job_id in self.store.aborted_at_open:
            log.warning("job %s was in flight at the last stop; marked Aborted", job_id)
        # Event ids continue above every id used before (a crash leaves a gap); the
        # ResultReady of the jobs just aborted is in the history and the outbox already.
        self.events.use_store(self.store)  # on the loop: two small queries
        self.auth = Authenticator.from_settings(s, self.store)
        await asyncio.to_thread(self.book.load)
        await asyncio.to_thread(self.store.apply_retention, **self._retention())
        for w in self.webhooks:
            w.start()
        if s.warm_kernels:
            # Open the port now: devices connect and kernels warm up in the background
            # (minutes on a first start), while /ready answers 503 {"warming": true}.
            self.warming = True
            self.ready_reason = "connecting devices"
            self._bring_up_task = asyncio.create_task(self._bring_up(warm=True),
                                                      name="station:bring-up")
        else:
            await self._bring_up(warm=False)

    async def _bring_up(self, *, warm: bool) -> None:
        try:
            with cancel.bound(self._stop_token):
                await self._connect_devices()
                self._start_loops()
                if warm:
                    self.ready_reason = "warming kernels"
                    await _in_daemon_thread(_warm_kernels)
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            if not warm:
                raise
            log.exception("station start failed")
            self.warming = False
            self.ready_reason = f"start failed: {exc}"
            self.sm.conditions.append(_condition("start_failed", str(exc), None))
            self.sm.to(State.ERROR, f"start failed: {exc}")
            return
        self.warming = False
        self.ready, self.ready_reason = True, "ready"

    def _start_loops(self) -> None:
        self._tasks = [
            asyncio.create_task(self._acquire_loop(), name="station:acquire"),
            asyncio.create_task(self._process_loop(), name="station:process"),
            asyncio.create_task(self._housekeeping(), name="station:retention"),
        ]
        if self.sm.conditions:
            c = self.sm.conditions[0]
            self.sm.to(State.ERROR, f"{c.device}: {c.text}")
        else:
            self.sm.initialized(any_prepared=self.book.any_prepared())

    async def _housekeeping(self, every_s: float = 3600.0) -> None:
        """Apply the store's retention once an hour (it also runs at every start)."""
        while True:
            await asyncio.sleep(every_s)
            try:
                await asyncio.to_thread(self.store.apply_retention, **self._retention())
            except Exception:  # a full disk must not stop inspections
                log.exception("retention failed")

    def _retention(self) -> dict[str, Any]:
        st = self.settings.store
        return {"keep_results_days": st.keep_results_days,
                "keep_artifacts_days": st.keep_artifacts_days,
                "keep_events_days": st.keep_events_days,
                "idempotency_window_s": self.settings.jobs.idempotency_window_s}

    async def _connect_devices(self) -> None:
        s = self.settings
        self.ready_reason = "connecting devices"
        if not self._given_devices:
            # The simulator starts with its part in place (the simulated camera reports
            # its size from it); a line has its part handling already running.
            await self.fixture.start(s.simulator.scene if s.mode == "simulator" else None)
            made = self.fixture.make_devices()
            self.devices = DeviceSet(_hardware_drivers(s)) if made is None else made
        try:
            await self.devices.connect_all(timeout_s=s.devices.connect_timeout_s)
        except DevicesNotConnectedError as failed:
            for kind, exc in failed.errors.items():
                code = getattr(exc, "code", "not_connected")
                self.sm.conditions.append(_condition(code, str(exc), kind))
                self.store.raise_condition(code, str(exc), kind)

    def begin_close(self) -> None:
        """The server is about to stop: end event streams now (call on the loop)."""
        if not self.closing.is_set():
            self.closing.set()
            self._publish("StationStopping")

    async def stop(self) -> None:
        # Work in threads ends at its next check (renders, processing): the process can
        # exit within seconds even while a large acquisition is being rendered.
        self._stop_token.set()
        self._cancel_work()
        self.begin_close()
        self.ready, self.ready_reason = False, "stopping"
        if self._bring_up_task is not None:
            self._bring_up_task.cancel()
            await asyncio.gather(self._bring_up_task, return_exceptions=True)
        if self._continuous is not None:
            self._continuous.cancel()
        if self._teach_task is not None:
            self._teach_task.cancel()
        for t in self._tasks:
            t.cancel()
        await asyncio.gather(*self._tasks, *(t for t in (self._continuous, self._teach_task)
                                             if t is not None), return_exceptions=True)
        self._tasks = []
        # Jobs cut off by a clean stop end now, with the reason and their ResultReady
        # (after a crash the store marks them Aborted at the next start instead).
        reason = "station stopped while the job was in flight"
        for job_id in list(self.in_flight):
            try:
                row = await asyncio.to_thread(self.store.get_result, job_id)
                part_id = row["part_id"] if row else None
                await self._close_result(job_id, part_id, "Aborted", None, reason,
                                         {"verdict": None, "reason": reason, "defects": []})
            except Exception:  # the store may be what failed; the next start cleans up
                log.exception("could not mark job %s aborted", job_id)
        self.in_flight.clear()
        # Laser off and displays dark first, whatever else fails afterwards.
        await self.devices.make_safe_all()
        await self.devices.close_all()
        await self.fixture.close()
        # Drain the webhook outbox for a bounded time; what is left goes after the next start.
        await asyncio.gather(*self._background, return_exceptions=True)
        drained = await asyncio.gather(*(w.drain(w.config.drain_s) for w in self.webhooks
                                         if w.running), return_exceptions=True)
        if any(d is not True for d in drained):
            log.warning("webhook deliveries still pending at stop; they resume at the next start")
        for w in self.webhooks:
            await w.close()
        await asyncio.to_thread(self.store.close)

    def context(self, taught: dict[str, Any] | None = None) -> MethodContext:
        return MethodContext(devices=self.devices, fixture=self.fixture, settings=self.settings,
                             taught=dict(taught or {}))

    # ------------------------------------------------------------------ system actions
    def system(self) -> dict[str, Any]:
        return {
            **self.sm.snapshot(),
            "mode": self.settings.mode,
            "ready": self.ready,
            "devices": sorted(self.devices),
            "queue": {"depth": self.queue.qsize(), "size": self.settings.jobs.queue_size},
            "in_flight": dict(self.in_flight),
            "uptime_s": round(time.time() - self.started_at, 3),
            "simulator": self.fixture.describe(),
        }

    async def halt(self, who: str) -> None:
        self.sm.require("halt")
        self._stop_continuous()
        old = self.sm.state.value
        # Halted first: an acquisition the stop below interrupts then ends as Aborted,
        # not as a device fault.
        self.sm.to(State.HALTED, f"halted by {who}")
        self._cancel_work()  # the acquiring and the processing job stop their threads
        await self.devices.make_safe_all()
        await self._abort_queued("station halted")
        await asyncio.to_thread(self.store.audit, who, "system.halt", "system", old,
                                State.HALTED.value)

    async def reset(self, who: str) -> None:
        """Leave Error/Halted: reconnect faulted devices; stay in Error while one still fails."""
        self.sm.require("reset")
        timeout = self.settings.devices.connect_timeout_s
        faulted = {c.device for c in self.sm.conditions
                   if c.device is not None and c.device in self.devices}
        if self.sm.state is State.HALTED:
            faulted = set(self.devices)
        still: list[tuple[str, BaseException]] = []
        try:
            await self.devices.connect_all(timeout_s=timeout, kinds=sorted(faulted),
                                           reconnect=True)
        except DevicesNotConnectedError as failed:
            still = sorted(failed.errors.items())
        for kind in faulted - {k for k, _ in still}:
            self.sm.clear(kind)
            await asyncio.to_thread(self.store.clear_conditions, kind)
        # Conditions without a device (station-level) are acknowledged by the reset itself.
        self.sm.conditions = [c for c in self.sm.conditions if c.device in self.devices]
        await asyncio.to_thread(self.store.audit, who, "system.reset", "system",
                                self.sm.state.value, None)
        if still:
            kind, exc = still[0]
            raise ConflictError(f"reset failed: {kind} still faulted: {exc}", device=kind,
                                hint="fix the device, then reset again")
        self.sm.to(self.sm.idle_state(any_prepared=self.book.any_prepared()), f"reset by {who}")

    def device_fault(self, exc: StationError, job_id: str | None = None) -> None:
        device = exc.device or "station"
        self.metrics.device_errors[(device, exc.code)] = (
            self.metrics.device_errors.get((device, exc.code), 0) + 1
        )
        self.store.raise_condition(exc.code, str(exc), device, job_id)
        self._stop_continuous()
        self.sm.fault(exc.code, str(exc), device)
        self._publish("ConditionRaised", code=exc.code, text=str(exc), device=device)

    # ------------------------------------------------------------------ recipes
    async def prepare(self, rid: str, who: str) -> asyncio.Task:
        """Start teaching ``rid``; returns the task (progress in ``book.progress``)."""
        self.sm.require("prepare")
        recipe = self.book.get(rid)
        if self._teach_task is not None and not self._teach_task.done():
            raise ConflictError("another recipe is being prepared", device="recipes",
                                hint="wait for RecipePrepared, then try again")
        if self.in_flight:
            raise ConflictError(f"{len(self.in_flight)} jobs in flight", device="recipes",
                                hint="prepare when the job queue is empty")
        self._check_budget(recipe, "teaching")
        self.book.progress[rid] = {"state": "preparing", "done": 0, "total": 0, "text": ""}
        self._teach_task = asyncio.create_task(self._prepare(recipe, who),
                                               name=f"station:prepare:{rid}")
        return self._teach_task

    async def continue_teach(self) -> None:
        self.fixture.confirm_part()

    async def _prepare(self, recipe: Recipe, who: str) -> None:
        rid = recipe.id
        ctx = self.context()

        async def progress(done: int, total: int, text: str) -> None:
            self.book.progress[rid] = {"state": "preparing", "done": done, "total": total,
                                       "text": text}
            self._publish("RecipePrepareProgress", recipe_id=rid, done=done, total=total,
                          text=text)

        self._teach_token = token = threading.Event()
        try:
            async with self._acquire_lock:
                with cancel.bound(token):
                    taught = await teach_recipe(ctx, recipe, progress)
                await asyncio.to_thread(self.book.save_taught, recipe, taught)
        except asyncio.CancelledError:
            self.book.progress[rid] = {"state": "idle"}
            raise
        except Exception as exc:
            self.book.progress[rid] = {"state": "failed", "error": str(exc)}
            self._publish("RecipePrepareFailed", recipe_id=rid, error=str(exc))
            if isinstance(exc, DeviceError):
                self.device_fault(exc)
            log.warning("prepare %s failed: %s", rid, exc)
            return
        self.book.progress[rid] = {"state": "prepared", "prepared_at": time.time()}
        await asyncio.to_thread(self.store.audit, who, "recipe.prepare", rid, None,
                                {"version": recipe.version, "taught": sorted(taught)})
        self._publish("RecipePrepared", recipe_id=rid, version=recipe.version)
        if self.sm.state is State.INITIALIZED:
            self.sm.to(State.READY, f"recipe {rid} prepared")

    async def unprepare(self, rid: str, who: str) -> None:
        """Forget what ``rid`` was taught (OPC 40100 UnprepareRecipe); Ready falls back to
        Initialized when no recipe stays prepared."""
        self.sm.require("edit_recipe")
        if (self._teach_task is not None and not self._teach_task.done()) or self.in_flight:
            raise ConflictError("a recipe is being prepared or jobs are in flight",
                                device="recipes", hint="unprepare when the station is idle")
        was = await asyncio.to_thread(self.book.unprepare, rid)
        await asyncio.to_thread(self.store.audit, who, "recipe.unprepare", rid, was, False)
        self._publish("RecipeUnprepared", recipe_id=rid)
        if self.sm.state is State.READY and not self.book.any_prepared():
            self.sm.to(State.INITIALIZED, f"recipe {rid} unprepared")

    async def abort(self, who: str) -> int:
        """OPC 40100 Abort: continuous mode ends and queued jobs end ``Aborted``; the part
        being acquired or processed is finished. Returns how many jobs were aborted."""
        self.sm.require("abort")
        task, n = self._continuous, self.queue.qsize()
        self._stop_continuous()
        if task is not None:
            await asyncio.gather(task, return_exceptions=True)
        await self._abort_queued(f"aborted by {who}")
        if self.sm.state is State.CONTINUOUS_EXECUTION:
            self.sm.to(State.SINGLE_EXECUTION if self.in_flight else
                       self.sm.idle_state(any_prepared=self.book.any_prepared()),
                       f"aborted by {who}")
        return n

    # ------------------------------------------------------------------ jobs
    async def submit(self, body: dict[str, Any], *, idempotency_key: str | None,
                     who: str) -> tuple[str, bool]:
        """Queue a job; returns ``(job_id, created)`` (``created`` False for a replay).

        Submissions are serialised (one short DB write each), so the idempotency check,
        the queue bound and the insert are one step: concurrent retries of one request
        get one job, and a full queue is never overfilled.
        """
        async with self._submit_lock:
            return await self._submit(body, idempotency_key, who)

    async def _submit(self, body: dict[str, Any], idempotency_key: str | None,
                      who: str) -> tuple[str, bool]:
        request_hash = hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()
        if idempotency_key is not None:
            prior = await asyncio.to_thread(self.store.by_idempotency_key, idempotency_key,
                                            window_s=self.settings.jobs.idempotency_window_s)
            if prior is not None:
                if prior["request_hash"] != request_hash:
                    raise IdempotencyError(
                        "Idempotency-Key was already used with a different request body",
                        device="jobs", hint="use a new key for a new job")
                return prior["job_id"], False
        self.sm.require("run_job")
        recipe = self.book.get(body["recipe_id"])
        if not self.book.is_prepared(recipe.id):
            raise ConflictError(f"recipe {recipe.id!r} (v{recipe.version}) is not prepared",
                                device="recipes",
                                hint=f"POST /api/v1/recipes/{recipe.id}/prepare first")
        if self.queue.full():
            raise QueueFullError(self.queue.qsize(), self.settings.jobs.retry_after_s)
        self._check_budget(recipe, "a job")
        job = Job(job_id=uuid.uuid4().hex, part_id=body["part_id"], recipe=recipe,
                  meas_id=body.get("meas_id"), created_at=time.time(),
                  scene=self.fixture.current_part())
        # Commit before answering: a job_id a client received always exists.
        await self._insert_job_row(job, {
            "job_id": job.job_id, "part_id": job.part_id, "recipe_id": recipe.id,
            "recipe_version": recipe.version, "meas_id": job.meas_id,
            "created_at": job.created_at, "idempotency_key": idempotency_key,
            "request_hash": request_hash, "submitted_by": who})
        # No await from here to the return: the row and the queue cannot part ways.
        self.in_flight[job.job_id] = "queued"
        self._idle.clear()
        self.queue.put_nowait(job)
        if self.sm.state is State.READY:
            self.sm.to(State.SINGLE_EXECUTION, f"job {job.job_id} for part {job.part_id}")
        return job.job_id, True

    async def _insert_job_row(self, job: Job, row: dict[str, Any]) -> None:
        """Insert ``job``'s row; when cancelled meanwhile, leave no row behind in Processing.

        ``asyncio.to_thread`` cannot stop its thread, so a cancellation (stopping
        continuous mode, a client hanging up) during the insert may still commit the row
        while the job never reaches the queue: it would stay ``Processing`` forever. On
        cancellation the insert is therefore awaited to its end and a committed row is
        closed ``Aborted`` — shielded, so a second cancellation cannot split it again —
        before the cancellation goes on.
        """
        insert = asyncio.ensure_future(asyncio.to_thread(self.store.insert_job, row))
        try:
            await asyncio.shield(insert)
        except asyncio.CancelledError:
            cleanup = asyncio.ensure_future(self._abort_unqueued(job, insert))
            while not cleanup.done():
                with contextlib.suppress(asyncio.CancelledError):
                    await asyncio.shield(cleanup)
            if not cleanup.cancelled() and cleanup.exception() is not None:
                log.error("could not close the cancelled job %s: %s", job.job_id,
                          cleanup.exception())
            raise

    async def _abort_unqueued(self, job: Job, insert: asyncio.Future) -> None:
        try:
            await insert
        except Exception:  # nothing was committed: nothing to close
            return
        await self._finish(job, "Aborted", None,
                           "submission cancelled before the job was queued", {})

    async def _acquire_loop(self) -> None:
        while True:
            # One part may be acquired ahead of the one being processed, no more: the
            # overlap the line needs, with at most two acquisitions in memory. The slot is
            # taken before the job leaves the queue, so the queue bound stays exact.
            await self._ahead.acquire()
            handed_over = False
            try:
                job = await self.queue.get()
                if job.job_id in self.in_flight:  # else: aborted while queued
                    handed_over = await self._acquire_one(job)
            finally:
                if not handed_over:
                    self._ahead.release()

    async def _acquire_one(self, job: Job) -> bool:
        """Acquire ``job``'s part and hand it to processing; False when the job ended here."""
        if self.sm.state in (State.ERROR, State.HALTED):
            await self._finish(job, "Aborted", None, f"station in {self.sm.state.value}", {})
            return False
        self.in_flight[job.job_id] = "acquiring"
        t_start = time.perf_counter()
        job.timings_s["queued"] = time.time() - job.created_at
        try:
            async with self._acquire_lock:
                await self.fixture.load(job.scene)
                method = get_method(job.recipe.method)
                taught = await asyncio.to_thread(self.book.taught, job.recipe)
                with cancel.bound(self._token(job.job_id)):
                    acq = await asyncio.wait_for(
                        method.acquire(self.context(taught), job.recipe),
                        self.settings.jobs.acquisition_timeout_s)
        except asyncio.CancelledError:
            raise
        except cancel.Cancelled as exc:
            await self._finish(job, "Aborted", None,
                               f"acquisition cancelled ({exc}; station "
                               f"{self.sm.state.value})", {})
            return False
        except (StationError, TimeoutError, OSError) as exc:
            if isinstance(exc, TimeoutError):
                # Stop the work, not only the wait: renders end at their next check,
                # the devices stop and the laser goes off.
                self._cancel_work(job.job_id)
                await self._make_safe(job.recipe.method)
            if self.sm.state is State.HALTED:
                await self._finish(job, "Aborted", None,
                                   f"station halted during the acquisition ({exc})", {})
                return False
            if isinstance(exc, TimeoutError):
                exc = DeviceError(f"acquisition exceeded "
                                  f"{self.settings.jobs.acquisition_timeout_s} s",
                                  device="station", code="timeout")
            elif isinstance(exc, OSError):
                exc = DeviceError(str(exc), device="station", code="os_error")
            self.device_fault(exc, job.job_id)
            await self._finish(job, "Failed", None, f"acquisition failed: {exc}",
                               {"error": exc.to_dict()})
            await self._abort_queued(f"station entered Error: {exc}")
            return False
        except Exception as exc:  # a bug in a method: fail the job, keep the station
            log.exception("acquisition of job %s crashed", job.job_id)
            await self._finish(job, "Failed", None, f"acquisition crashed: {exc!r}", {})
            return False
        wall = time.perf_counter() - t_start
        job.timings_s["acquisition"] = acq.timings_s.get("acquisition", wall)
        job.timings_s["transfer"] = acq.timings_s.get("transfer", 0.0)
        self.metrics.observe("acquisition", job.timings_s["acquisition"])
        self._publish("AcquisitionDone", job_id=job.job_id, part_id=job.part_id,
                      recipe_id=job.recipe.id, bytes=acq.nbytes)
        self.in_flight[job.job_id] = "waiting for processing"
        self._handover.put_nowait((job, acq, time.perf_counter()))
        return True

    async def _process_loop(self) -> None:
        while True:
            job, acq, _t = await self._handover.get()
            self._ahead.release()  # the next part may be acquired while this one is processed
            self.in_flight[job.job_id] = "processing"
            try:
                taught = self.book.taught(job.recipe)
                method = get_method(job.recipe.method)
                t0 = time.perf_counter()
                with cancel.bound(self._token(job.job_id)):
                    processed, decision = await asyncio.to_thread(
                        process_and_decide, method, acq, taught, job.recipe)
                job.timings_s["processing"] = time.perf_counter() - t0
                t1 = time.perf_counter()
                files = await asyncio.to_thread(self._write_artifacts, job, acq, processed,
                                                decision)
                job.timings_s["persistence"] = time.perf_counter() - t1
                content = {
                    **decision.content(),
                    "part_id": job.part_id,
                    "recipe": {"id": job.recipe.id, "version": job.recipe.version,
                               "method": job.recipe.method},
                    "artifacts": files,
                    "image_shape": list(processed.score.shape),
                }
                await self._finish(job, "Completed", decision.verdict, decision.reason, content)
            except asyncio.CancelledError:
                raise
            except cancel.Cancelled as exc:
                await self._finish(job, "Aborted", None,
                                   f"processing cancelled ({exc}; station "
                                   f"{self.sm.state.value})", {})
            except Exception as exc:
                log.exception("processing of job %s failed", job.job_id)
                await self._finish(job, "Failed", None, f"processing failed: {exc}", {})

    def _write_artifacts(self, job, acq, processed, decision) -> dict[str, int]:
        st = self.settings.store
        if not (st.save_images or st.save_raw):
            return {}
        folder = self.store.artifact_dir(job.job_id)
        npz = st.save_raw and st.raw_format == "npz"
        files: dict[str, Any] = {}
        if st.save_images:
            files = artifacts.write_artifacts(
                folder, processed.score, decision.mask, decision.labels,
                raw=acq.data if npz else None, png=st.render_png == "eager")
        elif npz:
            folder.mkdir(parents=True, exist_ok=True)
            np.savez(folder / "raw.npz", **acq.data)
            files["raw.npz"] = (folder / "raw.npz").stat().st_size
        if st.save_raw and not npz:
            files[archive.RAW_GROUP] = archive.write_raw(folder, acq, archive.job_attrs(job))
        return files

    async def _finish(self, job: Job, state: str, verdict: str | None, reason: str | None,
                      content: dict[str, Any]) -> None:
        t0 = time.perf_counter()
        content = {"verdict": verdict, "reason": reason, "defects": [], **content}
        content["timings_s"] = {k: round(v, 6) for k, v in job.timings_s.items()}
        # Trigger → result stored (the commit below adds a few ms more).
        content["timings_s"]["total"] = round(time.time() - job.created_at, 6)
        closed = await self._close_result(job.job_id, job.part_id, state, verdict, reason,
                                          content)
        if not closed:  # ended elsewhere already (its one ResultReady went then)
            self.in_flight.pop(job.job_id, None)
            if not self.in_flight:
                self._idle.set()
            return
        job.timings_s["persistence"] = job.timings_s.get("persistence", 0.0) + (
            time.perf_counter() - t0)
        for stage in ("transfer", "processing", "persistence"):
            if stage in job.timings_s:
                self.metrics.observe(stage, job.timings_s[stage])
        self.metrics.observe("total", time.time() - job.created_at)
        self.metrics.jobs[state] = self.metrics.jobs.get(state, 0) + 1
        if verdict:
            self.metrics.verdicts[verdict] = self.metrics.verdicts.get(verdict, 0) + 1
        self.in_flight.pop(job.job_id, None)
        self._tokens.pop(job.job_id, None)
        if not self.in_flight:
            self._idle.set()
        if not self.in_flight and self.sm.state is State.SINGLE_EXECUTION:
            self.sm.to(self.sm.idle_state(any_prepared=self.book.any_prepared()), "jobs done")

    async def _close_result(self, job_id: str, part_id: str | None, state: str,
                            verdict: str | None, reason: str | None,
                            content: dict[str, Any]) -> bool:
        """Store the final state with its one ``ResultReady`` (and its webhook deliveries) in
        one commit, then publish it; False when the job had been closed already."""
        event = self.events.allocate("ResultReady", job_id=job_id, part_id=part_id,
                                     result_state=state, verdict=verdict, reason=reason)
        keys = tuple(self.store.result_endpoints)
        try:
            closed = await asyncio.to_thread(self.store.finish_job, job_id, state, verdict,
                                             reason, content, event=event, endpoints=keys)
        except BaseException:
            # Not committed (or cancelled while committing: then it is in the store, and
            # SSE clients get it from there when they resume).
            self.events.cancel(event)
            raise
        if not closed:
            self.events.cancel(event)
            return False
        self.events.commit(event)
        self._notify_webhooks(keys)
        return True

    async def _abort_queued(self, reason: str) -> None:
        while not self.queue.empty():
            job = self.queue.get_nowait()
            if job.job_id in self.in_flight:
                await self._finish(job, "Aborted", None, reason, {})

    def _token(self, job_id: str) -> threading.Event:
        return self._tokens.setdefault(job_id, threading.Event())

    def _cancel_work(self, job_id: str | None = None) -> None:
        """Set the cancellation token of ``job_id`` (default: every job in flight and
        the running prepare)."""
        if job_id is None:
            self._teach_token.set()
        for jid in ([job_id] if job_id is not None else list(self.in_flight)):
            self._token(jid).set()

    async def _make_safe(self, method_name: str) -> None:
        """Stop the devices of ``method_name`` (scan stopped, laser off); never raises."""
        kinds = set(get_method(method_name).devices)
        await asyncio.gather(*(d.stop(success=False) for k, d in self.devices.items()
                               if k in kinds), return_exceptions=True)

    def _check_budget(self, recipe: Recipe, what: str) -> None:
        """Refuse work whose memory estimate exceeds ``jobs.memory_budget_mb`` (422)."""
        simulated = self.fixture.name == "simulator"
        budget.check(recipe, self.settings.jobs.memory_budget_mb, what,
                     scene=self.fixture.current_part() if simulated else None,
                     devices=self.devices, simulated=simulated)

    async def wait_idle(self, timeout_s: float = 60.0) -> None:
        """Wait until no job is queued or running (tests, benchmarks, shutdown)."""
        async with asyncio.timeout(timeout_s):
            await self._idle.wait()

    # ------------------------------------------------------------------ continuous mode
    async def start_continuous(self, recipe_id: str, part_prefix: str, who: str) -> None:
        self.sm.require("start_continuous")
        if not self.book.is_prepared(recipe_id):
            raise ConflictError(f"recipe {recipe_id!r} is not prepared", device="recipes")
        self.sm.to(State.CONTINUOUS_EXECUTION, f"continuous {recipe_id} by {who}")
        self._continuous = asyncio.create_task(self._continuous_loop(recipe_id, part_prefix),
                                               name="station:continuous")

    async def _continuous_loop(self, recipe_id: str, prefix: str) -> None:
        n = 0
        while self.sm.state is State.CONTINUOUS_EXECUTION:
            if self.queue.full():
                await asyncio.sleep(0.05)
                continue
            n += 1
            try:
                await self.submit({"part_id": f"{prefix}-{n}", "recipe_id": recipe_id},
                                  idempotency_key=None, who="continuous")
            except StationError:
                await asyncio.sleep(0.1)
            await asyncio.sleep(0)

    def _stop_continuous(self) -> None:
        if self._continuous is not None:
            self._continuous.cancel()
            self._continuous = None

    async def stop_continuous(self, who: str) -> None:
        self.sm.require("stop_continuous")
        task = self._continuous
        self._stop_continuous()
        if task is not None:
            await asyncio.gather(task, return_exceptions=True)
        self.sm.to(State.SINGLE_EXECUTION if self.in_flight else
                   self.sm.idle_state(any_prepared=self.book.any_prepared()),
                   f"continuous stopped by {who}")

    # ------------------------------------------------------------------ queries
    async def result(self, job_id: str) -> dict[str, Any]:
        r = await asyncio.to_thread(self.store.get_result, job_id)
        if r is None:
            raise NotFoundError(f"no job {job_id!r}", device="results")
        if job_id in self.in_flight:
            r["stage"] = self.in_flight[job_id]
        return r

    def place_part(self, scene: Any) -> dict[str, Any]:
        if self.fixture.name == "simulator":
            try:
                if isinstance(scene, str):  # a name in scenes_dir, never a path (issue 14)
                    from sim.scene import scene_file

                    folder = getattr(self.bench, "scenes_dir", None) or self.settings.scenes_dir
                    scene_file(scene.partition("#")[0], folder)
                elif not isinstance(scene, dict):
                    raise TypeError(f"a scene is a name or an inline mapping, got "
                                    f"{type(scene).__name__}")
            except (ValueError, TypeError) as exc:
                raise InvalidRequestError(f"invalid scene: {exc}", device="sim") from exc
        info = self.fixture.place(scene)  # NotFoundError on a line, 422 for a bad scene
        self._publish("PartPlaced", scene=info.get("name"))
        return info


def _condition(code: str, text: str, device: str | None):
    from station.state import Condition

    return Condition(code, text, device)


def _hardware_drivers(s: Settings) -> dict[str, Any]:
    devices: dict[str, Any] = {}
    d = s.devices
    if d.scanner is not None:
        from drivers.scanner import ScannerDevice

        devices["scanner"] = ScannerDevice.from_url(d.scanner.url,
                                                    line_timeout_s=d.scanner.line_timeout_s)
    if d.psd is not None:
        from drivers.psd import PsdDevice

        if d.psd.host:
            devices["psd"] = PsdDevice.tcp(d.psd.host, d.psd.port, unit=d.psd.unit,
                                           connections=d.psd.connections, window=d.psd.window,
                                           data_format=d.psd.data_format)
        else:
            devices["psd"] = PsdDevice.rtu(str(d.psd.serial_port), d.psd.baudrate,
                                           unit=d.psd.unit)
    if d.lfg is not None:
        from drivers.lfg import LfgClient

        devices["lfg"] = LfgClient(d.lfg.host, d.lfg.port)
    if d.light is not None:
        from drivers.light import LightController

        devices["light"] = LightController(d.light.host, d.light.port)
    if d.camera is not None:
        from drivers.camera import GenICamCamera

        devices["camera"] = GenICamCamera(cti=d.camera.cti, serial=d.camera.serial)
    return devices


async def _in_daemon_thread(fn: Callable[[], Any]) -> Any:
    """Run ``fn`` in a daemon thread: unlike ``asyncio.to_thread`` (whose threads the
    interpreter waits for at exit), a stop never waits for it (kernel compilation
    cannot be interrupted)."""
    loop = asyncio.get_running_loop()
    fut: asyncio.Future = loop.create_future()

    def settle(result: Any, exc: BaseException | None) -> None:
        if fut.done():
            return
        if exc is not None:
            fut.set_exception(exc)
        else:
            fut.set_result(result)

    def run() -> None:
        result, error = None, None
        try:
            result = fn()
        except BaseException as exc:  # handed to the awaiting task
            error = exc
        with contextlib.suppress(RuntimeError):  # the loop closed meanwhile
            loop.call_soon_threadsafe(settle, result, error)

    threading.Thread(target=run, name="station:warm-up", daemon=True).start()
    return await fut


def _arm_sim_faults(bench: Any, faults: Any) -> None:
    """Seeded random scanner faults in simulator mode (``simulator.faults``; soak runs)."""
    scanner_sim = getattr(bench, "scanner_sim", None)
    if faults.rate > 0 and scanner_sim is not None:
        from sim.chaos import arm_random_scanner_faults

        arm_random_scanner_faults(scanner_sim, rate=faults.rate, kinds=faults.kinds,
                                  seed=faults.seed)
    elif faults.rate > 0 and hasattr(bench, "arm_random_scanner_faults"):  # ProcessBench
        bench.arm_random_scanner_faults(rate=faults.rate, kinds=tuple(faults.kinds),
                                        seed=faults.seed)


def _warm_kernels() -> None:
    """Compile (or load from cache) the numba kernels once, so the first part is not slow."""
    rng = np.random.default_rng(0)
    a = rng.random((6, 6, 3, 3), dtype=np.float32)
    with contextlib.suppress(ImportError):
        from pipeline.gradient import deflection_gradient

        for d in ("cmd", "emd", "euclidean"):
            deflection_gradient(a, distance=d)
    with contextlib.suppress(ImportError):
        from pipeline.psd import jacobian_frobenius

        jacobian_frobenius(rng.random((6, 6, 2), dtype=np.float32))

"""The job pipeline: acquire (devices, one at a time) overlapped with process + decide.

Acquiring the next part overlaps processing the current one — the devices are the
bottleneck of a line, the CPU should never make them wait::

    submit ─▶ [queue, bounded] ─▶ acquire (devices, one at a time)
                                     │ AcquisitionDone
                                     ▼
                          [hand-over, 1 slot] ─▶ process + decide (thread) ─▶ persist ─▶ ResultReady

A device error during acquisition fails the job with its reason, records a condition
and puts the station into Error; queued jobs are then aborted (their parts were never
measured) and ``reset`` reconnects the faulted devices.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

import numpy as np

from drivers.errors import DeviceError, StationError
from pipeline import cancel
from station.inspection.methods import get_method
from station.inspection.quality import DEGRADED
from station.inspection.recipes import RecipeBook
from station.runtime.inspection import process_and_decide
from station.runtime.jobs import Job, JobService
from station.runtime.metrics import Metrics
from station.runtime.notify import Notifier
from station.runtime.results import ResultService
from station.runtime.rig import Rig
from station.settings import Settings
from station.state import State, StateMachine
from station.store.artifacts import RATIO_MAX

__all__ = ["Stages"]

log = logging.getLogger("station")


class Stages:
    """The acquire loop and the process loop of one station (started by ``Station``)."""

    def __init__(self, settings: Settings, sm: StateMachine, book: RecipeBook, rig: Rig,
                 jobs: JobService, results: ResultService, metrics: Metrics,
                 notifier: Notifier) -> None:
        self.settings, self.sm, self.book, self.rig = settings, sm, book, rig
        self.jobs, self.results, self.metrics, self.notifier = jobs, results, metrics, notifier
        self._handover: asyncio.Queue[tuple[Job, Any, float]] = asyncio.Queue(1)
        self._ahead = asyncio.Semaphore(1)

    async def acquire_loop(self) -> None:
        while True:
            # One part may be acquired ahead of the one being processed, no more: the
            # overlap the line needs, with at most two acquisitions in memory. The slot is
            # taken before the job leaves the queue, so the queue bound stays exact.
            await self._ahead.acquire()
            handed_over = False
            try:
                job = await self.jobs.queue.get()
                if job.job_id in self.jobs.in_flight:  # else: aborted while queued
                    handed_over = await self._acquire_one(job)
            finally:
                if not handed_over:
                    self._ahead.release()

    async def _acquire_one(self, job: Job) -> bool:
        """Acquire ``job``'s part and hand it to processing; False when the job ended here."""
        jobs = self.jobs
        if self.sm.state in (State.ERROR, State.HALTED):
            await jobs.finish(job, "Aborted", None, f"station in {self.sm.state.value}", {})
            return False
        jobs.in_flight[job.job_id] = "acquiring"
        t_start = time.perf_counter()
        job.timings_s["queued"] = time.time() - job.created_at
        timeout_s = self.settings.jobs.acquisition_timeout_s
        try:
            async with self.rig.exclusive():
                await self.rig.fixture.load(job.scene)
                method = get_method(job.recipe.method)
                taught = await asyncio.to_thread(self.book.taught, job.recipe)
                with cancel.bound(jobs.token(job.job_id)):
                    acq = await asyncio.wait_for(
                        method.acquire(self.rig.context(taught), job.recipe), timeout_s)
        except asyncio.CancelledError:
            raise
        except cancel.Cancelled as exc:
            await self._cancelled(job, "acquisition", exc)
            return False
        except (StationError, TimeoutError, OSError) as exc:
            if isinstance(exc, TimeoutError):
                # Stop the work, not only the wait: renders end at their next check,
                # the devices stop and the laser goes off.
                jobs.cancel_work(job.job_id)
                await self.rig.make_safe(job.recipe.method)
            if self.sm.state is State.HALTED:
                await jobs.finish(job, "Aborted", None,
                                  f"station halted during the acquisition ({exc})", {})
                return False
            if isinstance(exc, TimeoutError):
                exc = DeviceError(f"acquisition exceeded {timeout_s} s", device="station",
                                  code="timeout")
            elif isinstance(exc, OSError):
                exc = DeviceError(str(exc), device="station", code="os_error")
            self.rig.fault(exc, job.job_id)
            await jobs.finish(job, "Failed", None, f"acquisition failed: {exc}",
                              {"error": exc.to_dict()})
            await jobs.abort_queued(f"station entered Error: {exc}")
            return False
        except Exception as exc:  # a bug in a method: fail the job, keep the station
            log.exception("acquisition of job %s crashed", job.job_id)
            await jobs.finish(job, "Failed", None, f"acquisition crashed: {exc!r}", {})
            return False
        wall = time.perf_counter() - t_start
        job.timings_s["acquisition"] = acq.timings_s.get("acquisition", wall)
        job.timings_s["transfer"] = acq.timings_s.get("transfer", 0.0)
        self.metrics.observe("acquisition", job.timings_s["acquisition"])
        self.notifier.publish("AcquisitionDone", job_id=job.job_id, part_id=job.part_id,
                              recipe_id=job.recipe.id, bytes=acq.nbytes)
        jobs.in_flight[job.job_id] = "waiting for processing"
        self._handover.put_nowait((job, acq, time.perf_counter()))
        return True

    async def process_loop(self) -> None:
        while True:
            job, acq, _t = await self._handover.get()
            self._ahead.release()  # the next part may be acquired while this one is processed
            self.jobs.in_flight[job.job_id] = "processing"
            try:
                await self._process_one(job, acq)
            except asyncio.CancelledError:
                raise
            except cancel.Cancelled as exc:
                await self._cancelled(job, "processing", exc)
            except Exception as exc:
                log.exception("processing of job %s failed", job.job_id)
                await self.jobs.finish(job, "Failed", None, f"processing failed: {exc}", {})

    async def _process_one(self, job: Job, acq: Any) -> None:
        taught = self.book.taught(job.recipe)
        method = get_method(job.recipe.method)
        t0 = time.perf_counter()
        with cancel.bound(self.jobs.token(job.job_id)):
            processed, decision = await asyncio.to_thread(
                process_and_decide, method, acq, taught, job.recipe)
        job.timings_s["processing"] = time.perf_counter() - t0
        if decision.noise is not None and decision.noise.widened:
            # Station health, not the part: the light source or the detector has changed.
            log.warning("job %s (recipe %s): %s", job.job_id, job.recipe.id,
                        decision.noise.content()["warning"])
        t1 = time.perf_counter()
        files = await asyncio.to_thread(self.results.write_artifacts, job, acq, processed,
                                        decision)
        job.timings_s["persistence"] = time.perf_counter() - t1
        content = {
            **decision.content(),
            "part_id": job.part_id,
            "recipe": {"id": job.recipe.id, "version": job.recipe.version,
                       "method": job.recipe.method},
            "artifacts": files,
            "image_shape": list(processed.score.shape),
            # The score PNG: score ÷ threshold on one fixed map, y up (station/store/artifacts.py).
            "image_extent_mm": _extent_mm(processed),
            "image_scale": {"kind": "score/threshold", "max": RATIO_MAX, "y": "up"}
            if getattr(decision, "threshold_map", None) is not None else None,
        }
        await self.jobs.finish(job, "Completed", decision.verdict, decision.reason, content)
        self.metrics.count_reject(decision)
        if decision.degraded:
            # The measurement is bad, not (necessarily) the part: a condition on the
            # method's light source / detector (dashboard, OPC UA, PLC FAULT): every next
            # part would be measured as badly, so the line stops until a reset.
            devices = get_method(job.recipe.method).devices
            self.rig.fault(DeviceError(decision.reason or DEGRADED, device=devices[0]
                                       if devices else "station", code="acquisition_degraded"),
                           job.job_id)

    async def _cancelled(self, job: Job, stage: str, exc: cancel.Cancelled) -> None:
        await self.jobs.finish(job, "Aborted", None,
                               f"{stage} cancelled ({exc}; station {self.sm.state.value})", {})


def _extent_mm(processed: Any) -> list[float] | None:
    """``[x_min, x_max, y_min, y_max]`` of the score image's pixel edges (mm), or None."""
    try:
        x, y = (np.asarray(v, float).ravel() for v in (processed.x_mm, processed.y_mm))
    except (AttributeError, TypeError, ValueError):
        return None
    if x.size < 2 or y.size < 2 or not (np.isfinite(x).all() and np.isfinite(y).all()):
        return None
    dx, dy = (x[-1] - x[0]) / (x.size - 1), (y[-1] - y[0]) / (y.size - 1)
    return [round(float(v), 4) for v in (x[0] - dx / 2, x[-1] + dx / 2,
                                           y[0] - dy / 2, y[-1] + dy / 2)]

"""Jobs: the idempotent submit, the bounded queue, the jobs in flight and how a job ends.

A job is committed to the store before its id is answered, queued, acquired and
processed by :mod:`station.runtime.stages`, and closed exactly once by
:meth:`JobService.finish` — its final state, its one ``ResultReady`` and the metrics.
Each job in flight has a cancellation token (:mod:`pipeline.cancel`); a timeout, a halt
or a stop sets it and the job's renders and processing threads end at their next check.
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
from dataclasses import dataclass, field
from typing import Any

from station.errors import ConflictError, IdempotencyError, QueueFullError
from station.inspection.recipes import Recipe, RecipeBook
from station.runtime.metrics import Metrics
from station.runtime.notify import Notifier
from station.runtime.rig import Rig
from station.settings import Settings
from station.state import State, StateMachine
from station.store import Store
from station.store.space import StorageFullError

__all__ = ["Job", "JobService"]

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


class JobService:
    """Submit, queue, in-flight bookkeeping and the end of every job."""

    def __init__(self, settings: Settings, sm: StateMachine, store: Store, book: RecipeBook,
                 rig: Rig, metrics: Metrics, notifier: Notifier,
                 queue: asyncio.Queue[Job]) -> None:
        self.settings, self.sm, self.store, self.book = settings, sm, store, book
        self.rig, self.metrics, self.notifier = rig, metrics, notifier
        self.queue = queue
        self.in_flight: dict[str, str] = {}  # job_id -> stage
        self._submit_lock = asyncio.Lock()
        self._idle = asyncio.Event()
        #: Jobs that ended while the disk was full: job id → finish() arguments.
        self.unsaved: dict[str, tuple] = {}
        self._idle.set()
        #: Cancellation tokens (:mod:`pipeline.cancel`) of the jobs in flight; set on a
        #: timeout, a halt or a stop, they end the job's renders and processing threads.
        self._tokens: dict[str, threading.Event] = {}

    # ------------------------------------------------------------------ submit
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
            # Scoped per caller (``who``: role and token id/tag): one caller's key never
            # names another caller's job.
            idempotency_key = f"{who}\x1f{idempotency_key}"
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
        self.rig.check_budget(recipe, "a job")
        job = Job(job_id=uuid.uuid4().hex, part_id=body["part_id"], recipe=recipe,
                  meas_id=body.get("meas_id"), created_at=time.time(),
                  scene=self.rig.fixture.current_part())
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
        await self.finish(job, "Aborted", None,
                          "submission cancelled before the job was queued", {})

    # ------------------------------------------------------------------ the end of a job
    async def finish(self, job: Job, state: str, verdict: str | None, reason: str | None,
                     content: dict[str, Any]) -> None:
        """Close ``job`` (once): its result, its ``ResultReady``, metrics, the state."""
        t0 = time.perf_counter()
        content = {"verdict": verdict, "reason": reason, "defects": [], **content}
        content["timings_s"] = {k: round(v, 6) for k, v in job.timings_s.items()}
        # Trigger → result stored (the commit below adds a few ms more).
        content["timings_s"]["total"] = round(time.time() - job.created_at, 6)
        try:
            closed = await self.notifier.close_result(job.job_id, job.part_id, state,
                                                      verdict, reason, content)
        except StorageFullError:
            # The disk is full (the storage condition is raised): the outcome is kept here
            # and stored when space is back (StorageWatch → store_unsaved), not lost, and
            # the processing loop goes on.
            log.error("job %s ended %s but could not be stored (disk full); kept until "
                      "space is back", job.job_id, state)
            self.unsaved[job.job_id] = (job, state, verdict, reason, content)
            closed = False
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
        self.metrics.count_job(state, verdict)
        self.in_flight.pop(job.job_id, None)
        self._tokens.pop(job.job_id, None)
        if not self.in_flight:
            self._idle.set()
        if not self.in_flight and self.sm.state is State.SINGLE_EXECUTION:
            self.sm.to(self.sm.idle_state(any_prepared=self.book.any_prepared()), "jobs done")

    async def store_unsaved(self) -> None:
        """Store the outcomes a full disk held back (in the order the jobs ended)."""
        for job_id in list(self.unsaved):
            job, state, verdict, reason, content = self.unsaved.pop(job_id)
            self.in_flight.setdefault(job_id, "storing")
            await self.finish(job, state, verdict, reason, content)

    async def abort_queued(self, reason: str) -> None:
        """End every queued job ``Aborted`` (its part was never measured)."""
        while not self.queue.empty():
            job = self.queue.get_nowait()
            if job.job_id in self.in_flight:
                await self.finish(job, "Aborted", None, reason, {})

    async def abort_in_flight(self, reason: str) -> None:
        """A clean stop: jobs cut off end now, with the reason and their ResultReady (after a
        crash the store marks them Aborted at the next start instead)."""
        for job_id in list(self.in_flight):
            try:
                row = await asyncio.to_thread(self.store.get_result, job_id)
                part_id = row["part_id"] if row else None
                await self.notifier.close_result(job_id, part_id, "Aborted", None, reason,
                                                 {"verdict": None, "reason": reason,
                                                  "defects": []})
            except Exception:  # the store may be what failed; the next start cleans up
                log.exception("could not mark job %s aborted", job_id)
        self.in_flight.clear()

    def token(self, job_id: str) -> threading.Event:
        """The cancellation token of ``job_id``."""
        return self._tokens.setdefault(job_id, threading.Event())

    def cancel_work(self, job_id: str | None = None) -> None:
        """Set the cancellation token of ``job_id`` (default: every job in flight)."""
        for jid in ([job_id] if job_id is not None else list(self.in_flight)):
            self.token(jid).set()

    async def wait_idle(self, timeout_s: float = 60.0) -> None:
        """Wait until no job is queued or running (tests, benchmarks, shutdown)."""
        async with asyncio.timeout(timeout_s):
            await self._idle.wait()

"""Results and their files: queries, acknowledgement, artifacts, retention.

:class:`ResultService` reads the results store for the routes (a result in flight gets
its ``stage``), writes a job's artifacts (score image, overlay, raw data as npz or zarr)
and applies the store's retention at every start and once an hour.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from pipeline import optics
from station.errors import NotFoundError
from station.events import EventBus
from station.settings import Settings
from station.store import Store, archive, artifacts

__all__ = ["ResultService"]

log = logging.getLogger("station")
T = TypeVar("T")


class ResultService:
    """The results store as the routes and the job pipeline use it."""

    def __init__(self, settings: Settings, store: Store, in_flight: dict[str, str],
                 events: EventBus | None = None) -> None:
        self.settings, self.store, self._in_flight = settings, store, in_flight
        self._events = events  # ResultReady wakes the long polls (``wait_s``)

    async def get(self, job_id: str, *, wait_s: float = 0.0) -> dict[str, Any]:
        """One result; 404 for an unknown job. ``wait_s`` > 0: a long poll, answered when the
        job is no longer ``Processing`` or after ``wait_s`` (then still ``Processing``)."""
        r = await self._wait(lambda: self._get(job_id),
                             lambda r: r["result_state"] != "Processing", wait_s)
        if job_id in self._in_flight:
            r["stage"] = self._in_flight[job_id]
        return r

    async def _get(self, job_id: str) -> dict[str, Any]:
        r = await asyncio.to_thread(self.store.get_result, job_id)
        if r is None:
            raise NotFoundError(f"no job {job_id!r}", device="results")
        return r

    async def page(self, *, limit: int, wait_s: float = 0.0, **query: Any) -> dict[str, Any]:
        """Newest first, ``limit`` at most, with the cursor of the next page. ``wait_s`` > 0:
        a long poll, answered when the page has a result or after ``wait_s`` (then empty)."""
        items = await self._wait(
            lambda: asyncio.to_thread(self.store.list_results, limit=limit, **query),
            bool, wait_s)
        return {"items": items, "next": items[-1]["seq"] if len(items) == limit else None}

    async def _wait(self, fetch: Callable[[], Awaitable[T]], done: Callable[[T], bool],
                    wait_s: float) -> T:
        """``fetch()`` again at each ``ResultReady`` until ``done`` or ``wait_s`` passed (or
        the station stops); the first answer at once when it is done or nobody waits."""
        value = await fetch()
        if done(value) or wait_s <= 0 or self._events is None:
            return value
        q = self._events.subscribe()
        try:
            value = await fetch()  # subscribed: a result that ends now is not missed
            loop = asyncio.get_running_loop()
            deadline = loop.time() + wait_s
            while not done(value):
                try:
                    event = await asyncio.wait_for(q.get(), deadline - loop.time())
                except TimeoutError:
                    break
                if event.type == "StationStopping":
                    break
                if event.type == "ResultReady":
                    value = await fetch()
        finally:
            self._events.unsubscribe(q)
        return value

    async def acknowledge(self, job_id: str, who: str, *, by: str | None = None
                          ) -> dict[str, Any]:
        """An operator saw this result (recorded with ``by`` — default ``who`` — and when;
        audited as ``who``)."""
        await self.get(job_id)
        # the acknowledgement (recorded as ``by``) and its audit row (as ``who``): one
        # transaction (Store.acknowledge)
        await asyncio.to_thread(self.store.acknowledge, job_id, who, by)
        return await self.get(job_id)

    async def counts(self) -> dict[tuple[str, str | None], int]:
        """Finished and unfinished jobs by (result state, verdict)."""
        return await asyncio.to_thread(self.store.counts)

    async def completed(self, recipe_id: str | None, n: int) -> list[dict[str, Any]]:
        """The newest ``n`` completed results (newest first)."""
        return await asyncio.to_thread(self._completed, recipe_id, n)

    def _completed(self, recipe_id: str | None, n: int, *, max_pages: int = 10) -> list[dict]:
        # Pages past failed and aborted ones; bounded so a long run of failures cannot
        # make the call scan the whole store.
        out: list[dict] = []
        before = None
        for _ in range(max_pages):
            page = self.store.list_results(recipe_id=recipe_id, limit=max(n, 50),
                                           before_seq=before)
            out += [r for r in page if r["result_state"] == "Completed"
                    and r["finished_at"] is not None]
            if len(out) >= n or len(page) < max(n, 50):
                break
            before = page[-1]["seq"]
        return out[:n]

    # ------------------------------------------------------------------ artifacts
    async def artifact(self, job_id: str, name: str) -> tuple[Path, str]:
        """The file of artifact ``name`` of ``job_id`` and its media type; ``score.png`` is
        rendered on the first request."""
        if name not in artifacts.ARTIFACT_KINDS:
            raise NotFoundError(f"unknown artifact {name!r}", device="results",
                                hint=f"one of {sorted(artifacts.ARTIFACT_KINDS)}")
        folder = self.store.artifact_dir(job_id)
        path = folder / name
        if name == "score.png" and not path.is_file() and (folder / "overlay.npz").is_file():
            path = await asyncio.to_thread(artifacts.render_png, folder)
        if not path.is_file():
            raise NotFoundError(f"job {job_id!r} has no {name}", device="results",
                                hint="artifacts expire after store.keep_artifacts_days")
        return path, artifacts.ARTIFACT_KINDS[name]

    def write_artifacts(self, job: Any, acq: Any, processed: Any,
                        decision: Any) -> dict[str, int]:
        """Write what ``store`` settings ask for; returns file name → bytes (blocking)."""
        st = self.settings.store
        if not (st.save_images or st.save_raw):
            return {}
        folder = self.store.artifact_dir(job.job_id)
        npz = st.save_raw and st.raw_format == "npz"
        files: dict[str, Any] = {}
        if st.save_images:
            files = artifacts.write_artifacts(
                folder, processed.score, decision.mask, decision.labels,
                raw=acq.data if npz else None, png=st.render_png == "eager",
                threshold=getattr(decision, "threshold_map", None))
            fit = getattr(decision, "lens_fit", None)
            w = (getattr(processed, "beams", None) or {}).get("w")
            if fit is not None and w is not None and decision.mask is not None:
                # the part's power map (issue 24): local power and the fit's residual
                power, residual = optics.power_map(w, processed.x_mm, processed.y_mm, fit)
                files.update(artifacts.write_power_map(
                    folder, power, residual, decision.mask, fit.power_dpt,
                    x_mm=processed.x_mm, y_mm=processed.y_mm))
        elif npz:
            folder.mkdir(parents=True, exist_ok=True)
            np.savez(folder / "raw.npz", **acq.data)
            files["raw.npz"] = (folder / "raw.npz").stat().st_size
        if st.save_raw and not npz:
            files[archive.RAW_GROUP] = archive.write_raw(folder, acq, archive.job_attrs(job))
        return files

    # ------------------------------------------------------------------ retention
    async def apply_retention(self) -> None:
        st = self.settings.store
        await asyncio.to_thread(self.store.apply_retention,
                                keep_results_days=st.keep_results_days,
                                keep_artifacts_days=st.keep_artifacts_days,
                                keep_events_days=st.keep_events_days,
                                idempotency_window_s=self.settings.jobs.idempotency_window_s)

    async def housekeeping(self, every_s: float = 3600.0) -> None:
        """Apply the store's retention once an hour (it also runs at every start)."""
        while True:
            await asyncio.sleep(every_s)
            try:
                await self.apply_retention()
            except Exception:  # a full disk must not stop inspections
                log.exception("retention failed")

"""Light-field generator calibration (thesis 3.2): run it, keep its record, evaluate f_LF.

The calibration runs Alg. 3.1 with the telecentric camera on an empty field and assigns
the central pixels to the microlenses (Fig. 3.4); ``LfgCalibrationProgress`` events
report every image, ``LfgCalibrated`` or ``LfgCalibrationFailed`` the end. It takes the
devices to itself (:meth:`Rig.exclusive`), so no inspection drives them meanwhile, and
it ends with the station. The record is stored with the station's data
(``<var_dir>/calibration/lfg.json``, written atomically, audited) and survives restarts.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import time
from pathlib import Path
from typing import Any

from station.errors import ConflictError, NotFoundError
from station.runtime.jobs import JobService
from station.runtime.notify import Notifier
from station.runtime.rig import Rig
from station.settings import Settings
from station.state import StateMachine
from station.store import Store

__all__ = ["CalibrationService"]


class CalibrationService:
    """The LFG calibration of one station: at most one running, its progress, its record."""

    def __init__(self, settings: Settings, sm: StateMachine, store: Store, rig: Rig,
                 jobs: JobService, notifier: Notifier) -> None:
        self.settings, self.sm, self.store, self.rig = settings, sm, store, rig
        self.jobs, self.notifier = jobs, notifier
        self.task: asyncio.Task | None = None
        self.progress: dict[str, Any] = {"state": "idle"}

    @property
    def path(self) -> Path:
        return Path(self.settings.var_dir) / "calibration" / "lfg.json"

    async def start(self, options: dict[str, Any], who: str, *, wait: bool = False,
                    timeout_s: float = 600) -> dict[str, Any]:
        """Start a calibration (needs an empty field); with ``wait`` return when it ended
        or ``timeout_s`` passed. Returns :meth:`status`."""
        if "lfg" not in self.rig.devices or "camera" not in self.rig.devices:
            raise NotFoundError("the LFG calibration needs a camera and an lfg device",
                                device="lfg", hint="configure both under 'devices'")
        self.sm.require("prepare")
        if self.task is not None and not self.task.done():
            raise ConflictError("a calibration is already running", device="lfg",
                                hint="wait for LfgCalibrated, then try again")
        if self.jobs.in_flight:
            raise ConflictError(f"{len(self.jobs.in_flight)} jobs in flight", device="lfg",
                                hint="calibrate when the job queue is empty")
        self.progress = {"state": "running", "done": 0, "total": 0, "text": "starting"}
        self.task = asyncio.create_task(self._run(options, who), name="station:calibrate-lfg")
        if wait:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(asyncio.shield(self.task), timeout_s)
        return await self.status()

    async def _run(self, options: dict[str, Any], who: str) -> None:
        from station.inspection.methods.camera import calibrate_lfg

        async def progress(done: int, total: int, text: str) -> None:
            self.progress = {"state": "running", "done": done, "total": total, "text": text}
            self.notifier.publish("LfgCalibrationProgress", done=done, total=total, text=text)

        try:
            async with self.rig.exclusive():
                cal = await calibrate_lfg(self.rig.context(), options, progress)
            record = {**cal.to_dict(), "calibrated_at": time.time()}
            await asyncio.to_thread(self._save, record)
            await asyncio.to_thread(self.store.audit, who, "lfg.calibrate", "lfg", None,
                                    _summary(record))
        except asyncio.CancelledError:
            self.progress = {"state": "idle"}
            raise
        except Exception as exc:
            self.progress = {"state": "failed", "error": str(exc)}
            self.notifier.publish("LfgCalibrationFailed", error=str(exc))
            return
        self.progress = {"state": "done", "finished_at": record["calibrated_at"]}
        self.notifier.publish("LfgCalibrated", **(_summary(record) or {}))

    async def status(self) -> dict[str, Any]:
        """The running calibration's progress and the stored record's summary (or None)."""
        record = await asyncio.to_thread(self._load)
        return {"progress": self.progress, "calibration": _summary(record)}

    async def record(self) -> dict[str, Any]:
        """The stored record; 404 before the first calibration."""
        record = await asyncio.to_thread(self._load)
        if record is None:
            raise NotFoundError("the light-field generator has not been calibrated",
                                device="lfg",
                                hint="POST /api/v1/calibration/lfg with an empty field")
        return record

    async def pixel(self, x_mm: float, y_mm: float, theta_deg: float,
                    phi_deg: float) -> dict[str, Any]:
        """``f_LF(x, y, θ, φ)`` (Eq. 3.6) with the stored record."""
        import numpy as np

        from pipeline.lfg_calibration import LfgCalibration, f_lf

        cal = LfgCalibration.from_dict(await self.record())
        px, ok = f_lf(cal, np.asarray(x_mm), np.asarray(y_mm), np.asarray(theta_deg),
                      np.asarray(phi_deg))
        return {"pixel": [int(px[0]), int(px[1])], "ok": bool(ok)}

    def tasks(self) -> list[asyncio.Task]:
        """The background task to end when the station stops (displays dark, no leak)."""
        return [self.task] if self.task is not None else []

    def _load(self) -> dict[str, Any] | None:
        if not self.path.is_file():
            return None
        return json.loads(self.path.read_text())

    def _save(self, record: dict[str, Any]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps(record))
        os.replace(tmp, self.path)


def _summary(record: dict[str, Any] | None) -> dict[str, Any] | None:
    if record is None:
        return None
    usable = [v for row in record["usable"] for v in row]
    return {
        "calibrated_at": record.get("calibrated_at"),
        "lens_grid": [len(record["usable"]), len(record["usable"][0]) if usable else 0],
        "usable_lenses": int(sum(usable)),
        "unusable_lenses": int(len(usable) - sum(usable)),
        "lens_rotation_deg": record["lens_rotation_deg"],
        "lens_pitch_px": record["lens_pitch_px"],
        "display_shape": record["display_shape"],
        **{k: record.get("extra", {}).get(k) for k in ("images", "seconds", "decoded_fraction")},
    }

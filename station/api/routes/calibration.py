"""Light-field generator calibration (thesis 3.2): start it, follow it, read the result.

``POST /api/v1/calibration/lfg`` runs Alg. 3.1 with the telecentric camera on an
empty field and assigns the central pixels to the microlenses (Fig. 3.4);
``LfgCalibrationProgress`` events report every image, ``LfgCalibrated`` or
``LfgCalibrationFailed`` the end. The result is stored with the station's data
(``<var_dir>/calibration/lfg.json``, written atomically, audited) and survives
restarts; ``GET /api/v1/calibration/lfg`` returns its summary and the state of a
running calibration, ``GET /api/v1/calibration/lfg/data`` the whole record
(central pixels per lens, the camera-to-display map), and
``GET /api/v1/calibration/lfg/pixel`` evaluates ``f_LF`` (Eq. 3.6) for one ray.

Design choice: the running task and its progress live on ``app.state`` (one per
app, no module globals); the calibration takes the station's acquisition lock
so no inspection drives the devices at the same time.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import time
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Body, Query, Request
from fastapi.responses import JSONResponse

from station.api.deps import Admin, Operator, StationDep
from station.errors import ConflictError, NotFoundError

router = APIRouter(prefix="/api/v1/calibration", tags=["calibration"])


def calibration_path(station: Any) -> Path:
    return Path(station.settings.var_dir) / "calibration" / "lfg.json"


def _state(request: Request) -> dict[str, Any]:
    st = getattr(request.app.state, "lfg_calibration", None)
    if st is None:
        st = {"task": None, "progress": {"state": "idle"}}
        request.app.state.lfg_calibration = st
    return st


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


def _load(station: Any) -> dict[str, Any] | None:
    path = calibration_path(station)
    if not path.is_file():
        return None
    return json.loads(path.read_text())


def _save(station: Any, record: dict[str, Any]) -> None:
    path = calibration_path(station)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(record))
    os.replace(tmp, path)


def _publish(station: Any, type_: str, **data: Any) -> None:
    station.publish(type_, **data)  # the bus and the webhooks


async def _run(station: Any, st: dict[str, Any], options: dict[str, Any], who: str) -> None:
    from station.methods.camera import calibrate_lfg

    async def progress(done: int, total: int, text: str) -> None:
        st["progress"] = {"state": "running", "done": done, "total": total, "text": text}
        _publish(station, "LfgCalibrationProgress", done=done, total=total, text=text)

    try:
        async with station.exclusive():
            cal = await calibrate_lfg(station.context(), options, progress)
        record = {**cal.to_dict(), "calibrated_at": time.time()}
        await asyncio.to_thread(_save, station, record)
        await asyncio.to_thread(station.store.audit, who, "lfg.calibrate", "lfg", None,
                                _summary(record))
    except asyncio.CancelledError:
        st["progress"] = {"state": "idle"}
        raise
    except Exception as exc:
        st["progress"] = {"state": "failed", "error": str(exc)}
        _publish(station, "LfgCalibrationFailed", error=str(exc))
        return
    st["progress"] = {"state": "done", "finished_at": record["calibrated_at"]}
    _publish(station, "LfgCalibrated", **(_summary(record) or {}))


@router.post("/lfg", operation_id="calibrate_lfg",
             responses={202: {"description": "calibration started"}})
async def start_calibration(
    request: Request, station: StationDep, caller: Admin,
    body: dict[str, Any] | None = Body(None),
    wait: bool = Query(False, description="answer only when the calibration ended"),
    timeout_s: float = Query(600, gt=0, le=3600),
) -> JSONResponse:
    """Calibrate the light-field generator (needs an empty field: remove the part).

    Body (optional): camera options (``exposure_us``, ``pixel_mm``, ``read_noise_dn``,
    ``gain_dn_per_e``, ``code``) and ``max_rotation_deg``.
    """
    if "lfg" not in station.devices or "camera" not in station.devices:
        raise NotFoundError("the LFG calibration needs a camera and an lfg device",
                            device="lfg", hint="configure both under 'devices'")
    station.sm.require("prepare")
    st = _state(request)
    if st["task"] is not None and not st["task"].done():
        raise ConflictError("a calibration is already running", device="lfg",
                            hint="wait for LfgCalibrated, then try again")
    if station.in_flight:
        raise ConflictError(f"{len(station.in_flight)} jobs in flight", device="lfg",
                            hint="calibrate when the job queue is empty")
    st["progress"] = {"state": "running", "done": 0, "total": 0, "text": "starting"}
    st["task"] = asyncio.create_task(_run(station, st, dict(body or {}), caller.who),
                                     name="station:calibrate-lfg")
    # The station cancels and awaits its background tasks when it stops; a calibration
    # running at shutdown must end with it (displays dark, no leaked task).
    station.adopt_task(st["task"])
    if wait:
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(asyncio.shield(st["task"]), timeout_s)
        out = await _status(request, station)
        return JSONResponse(out, status_code=200 if st["progress"]["state"] == "done" else 409)
    return JSONResponse(await _status(request, station), status_code=202)


async def _status(request: Request, station: Any) -> dict[str, Any]:
    record = await asyncio.to_thread(_load, station)
    return {"progress": _state(request)["progress"], "calibration": _summary(record)}


@router.get("/lfg", operation_id="get_lfg_calibration")
async def get_calibration(request: Request, station: StationDep, caller: Operator) -> dict:
    """State of a running calibration and the summary of the stored one (or ``null``)."""
    return await _status(request, station)


@router.get("/lfg/data", operation_id="get_lfg_calibration_data")
async def get_calibration_data(station: StationDep, caller: Operator) -> dict:
    """The stored calibration record: central pixels ``[v, u]`` per lens, usable mask,
    the camera-to-display map, lens rotation and lattice phase."""
    record = await asyncio.to_thread(_load, station)
    if record is None:
        raise NotFoundError("the light-field generator has not been calibrated", device="lfg",
                            hint="POST /api/v1/calibration/lfg with an empty field")
    return record


@router.get("/lfg/pixel", operation_id="lfg_pixel_for_ray")
async def pixel_for_ray(
    station: StationDep, caller: Operator,
    x_mm: float = Query(..., ge=-1e4, le=1e4, allow_inf_nan=False,
                        description="ray origin x in the generator plane (camera frame)"),
    y_mm: float = Query(..., ge=-1e4, le=1e4, allow_inf_nan=False, description="ray origin y"),
    theta_deg: float = Query(0.0, gt=-90, lt=90, description="direction: tan θ = dx/dz"),
    phi_deg: float = Query(0.0, gt=-90, lt=90, description="direction: tan φ = dy/dz"),
) -> dict:
    """``f_LF(x, y, θ, φ)`` (Eq. 3.6): the display pixel ``[v, u]`` that emits the ray, or
    ``ok: false`` when its microlens is unusable or the angle needs a neighbour's lens."""
    import numpy as np

    from pipeline.lfg_calibration import LfgCalibration, f_lf

    record = await asyncio.to_thread(_load, station)
    if record is None:
        raise NotFoundError("the light-field generator has not been calibrated", device="lfg",
                            hint="POST /api/v1/calibration/lfg with an empty field")
    cal = LfgCalibration.from_dict(record)
    px, ok = f_lf(cal, np.asarray(x_mm), np.asarray(y_mm), np.asarray(theta_deg),
                  np.asarray(phi_deg))
    return {"pixel": [int(px[0]), int(px[1])], "ok": bool(ok)}

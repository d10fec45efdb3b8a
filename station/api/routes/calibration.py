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

The work, the running task and its progress are the station's
:class:`~station.runtime.calibration.CalibrationService`.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Body, Query
from fastapi.responses import JSONResponse

from station.api import models
from station.api.deps import Admin, CalibrationDep, Operator

router = APIRouter(prefix="/api/v1/calibration", tags=["calibration"])


@router.post("/lfg", operation_id="calibrate_lfg", response_model=models.CalibrationStatus,
             responses={202: {"description": "calibration started",
                              "model": models.CalibrationStatus}})
async def start_calibration(
    calibration: CalibrationDep, caller: Admin,
    body: dict[str, Any] | None = Body(None),
    wait: bool = Query(False, description="answer only when the calibration ended"),
    timeout_s: float = Query(600, gt=0, le=3600),
) -> JSONResponse:
    """Calibrate the light-field generator (needs an empty field: remove the part).

    Body (optional): camera options (``exposure_us``, ``pixel_mm``, ``read_noise_dn``,
    ``gain_dn_per_e``, ``code``) and ``max_rotation_deg``.
    """
    out = await calibration.start(dict(body or {}), caller.who, wait=wait, timeout_s=timeout_s)
    if wait:
        return JSONResponse(out, status_code=200 if out["progress"]["state"] == "done" else 409)
    return JSONResponse(out, status_code=202)


@router.get("/lfg", operation_id="get_lfg_calibration", response_model=models.CalibrationStatus)
async def get_calibration(calibration: CalibrationDep, caller: Operator) -> dict:
    """State of a running calibration and the summary of the stored one (or ``null``)."""
    return await calibration.status()


@router.get("/lfg/data", operation_id="get_lfg_calibration_data",
            response_model=models.CalibrationRecord)
async def get_calibration_data(calibration: CalibrationDep, caller: Operator) -> dict:
    """The stored calibration record: central pixels ``[v, u]`` per lens, usable mask,
    the camera-to-display map, lens rotation and lattice phase."""
    return await calibration.record()


@router.get("/lfg/pixel", operation_id="lfg_pixel_for_ray", response_model=models.PixelForRay)
async def pixel_for_ray(
    calibration: CalibrationDep, caller: Operator,
    x_mm: float = Query(..., ge=-1e4, le=1e4, allow_inf_nan=False,
                        description="ray origin x in the generator plane (camera frame)"),
    y_mm: float = Query(..., ge=-1e4, le=1e4, allow_inf_nan=False, description="ray origin y"),
    theta_deg: float = Query(0.0, gt=-90, lt=90, description="direction: tan θ = dx/dz"),
    phi_deg: float = Query(0.0, gt=-90, lt=90, description="direction: tan φ = dy/dz"),
) -> dict:
    """``f_LF(x, y, θ, φ)`` (Eq. 3.6): the display pixel ``[v, u]`` that emits the ray, or
    ``ok: false`` when its microlens is unusable or the angle needs a neighbour's lens."""
    return await calibration.pixel(x_mm, y_mm, theta_deg, phi_deg)

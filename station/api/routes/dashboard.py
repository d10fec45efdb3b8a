"""The operator dashboard: the page at ``/``, its static files, and the few read-only
views it needs that the REST resources do not give in one call.

The dashboard is plain HTML/CSS/JS under ``station/static/`` — nothing is built,
vendored or fetched at run time, so it works on a plant network without internet.
The page and its scripts are public (they hold no data); every data call the page
makes carries the operator's bearer token, like any other client.

Design choice: the views here are *derived* and read-only (counters, cycle-time
trend, device status, the simulator's scene list, benchmark charts); anything that
changes the station goes through the ordinary resources (jobs, recipes, system,
sim), so the dashboard cannot do what the API would refuse.
"""

from __future__ import annotations

import asyncio
import mimetypes
import time
from pathlib import Path
from typing import Any

import yaml
from fastapi import APIRouter, Query
from fastapi.responses import FileResponse, RedirectResponse

from station.api import models
from station.api.deps import Operator, ResultsDep, RigDep, SettingsDep, stop_role
from station.errors import NotFoundError
from station.settings import REPO_ROOT

router = APIRouter(tags=["dashboard"])

STATIC_DIR = Path(__file__).resolve().parent.parent.parent / "static"
#: Where the evaluation writes its PNG charts (searched in this order, newest wins on a clash).
CHART_DIRS = (REPO_ROOT / "bench" / "out", REPO_ROOT / "docs")
_NO_CACHE = {"Cache-Control": "no-cache"}


# ---------------------------------------------------------------------- page and files
@router.get("/", include_in_schema=False)
async def index() -> FileResponse:
    return FileResponse(STATIC_DIR / "index.html", media_type="text/html", headers=_NO_CACHE)


@router.get("/dashboard", include_in_schema=False)
async def dashboard_alias() -> RedirectResponse:
    return RedirectResponse("/")


@router.get("/static/{path:path}", include_in_schema=False)
async def static_file(path: str) -> FileResponse:
    """A file under ``station/static`` (no directory listing, no way out of the folder)."""
    return FileResponse(_inside(STATIC_DIR, path), media_type=_media_type(path),
                        headers=_NO_CACHE)


def _inside(folder: Path, rel: str) -> Path:
    target = (folder / rel).resolve()
    if not target.is_relative_to(folder.resolve()) or not target.is_file():
        raise NotFoundError(f"no file {rel!r}", device="dashboard")
    return target


def _media_type(path: str) -> str:
    # The platform's mime table may lack .js/.svg on minimal images; name the ones we use.
    ext = Path(path).suffix.lower()
    known = {".js": "text/javascript", ".css": "text/css", ".svg": "image/svg+xml",
             ".html": "text/html", ".png": "image/png", ".ico": "image/x-icon"}
    return known.get(ext) or mimetypes.guess_type(path)[0] or "application/octet-stream"


# ---------------------------------------------------------------------- who am I
@router.get("/api/v1/dashboard/whoami", operation_id="dashboard_whoami",
            response_model=models.WhoAmI)
async def whoami(settings: SettingsDep, caller: Operator) -> dict:
    """The caller's role, so the page can label what it may do (the server still decides)."""
    return {"role": caller.role, "who": caller.who, "mode": settings.mode,
            "stop_role": stop_role(settings)}


# ---------------------------------------------------------------------- counters
@router.get("/api/v1/dashboard/stats", operation_id="dashboard_stats",
            response_model=models.DashboardStats)
async def stats(results: ResultsDep, caller: Operator,
                window: int = Query(50, ge=1, le=500,
                                    description="recent results for the cycle-time trend"),
                recipe_id: str | None = None) -> dict:
    """Counters since the store began (parts, OK, NOK, errors, yield) and the cycle-time
    trend of the last ``window`` completed jobs.

    Per job: ``cycle_s`` = the station's own time for the part (start of acquisition →
    result: trigger → result minus the time the job waited in the queue, so a full queue
    in continuous mode does not read as a slow station), ``total_s`` = trigger → result,
    ``interval_s`` = time since the previous completed result (throughput), and the stage
    timings. ``cycle`` gives min/mean/max of ``cycle_s``.

    ``parts`` counts finished jobs; ``errors`` those that produced no verdict (Failed or
    Aborted); ``processing`` the unfinished ones; ``yield`` is OK / (OK + NOK), or
    ``null`` before the first verdict.
    """
    counts = await results.counts()
    ok = sum(n for (state, v), n in counts.items() if state == "Completed" and v == "OK")
    nok = sum(n for (state, v), n in counts.items() if state == "Completed" and v == "NOK")
    failed = sum(n for (state, _), n in counts.items() if state == "Failed")
    aborted = sum(n for (state, _), n in counts.items() if state == "Aborted")
    processing = sum(n for (state, _), n in counts.items() if state == "Processing")
    rows = await results.completed(recipe_id, window)
    trend = []
    previous = None
    for r in reversed(rows):  # oldest first, as a chart reads
        timings = (r["content"] or {}).get("timings_s", {})
        total = r["finished_at"] - r["created_at"]
        queued = timings.get("queued", 0.0)
        queued = queued if isinstance(queued, int | float) and 0 <= queued <= total else 0.0
        trend.append({
            **{f"{k}_s": v for k, v in timings.items() if isinstance(v, int | float)},
            "seq": r["seq"], "job_id": r["job_id"], "part_id": r["part_id"],
            "verdict": (r["content"] or {}).get("verdict"),
            "cycle_s": round(total - queued, 6),
            "total_s": round(total, 6),
            "interval_s": None if previous is None else round(r["finished_at"] - previous, 6),
        })
        previous = r["finished_at"]
    totals = [p["cycle_s"] for p in trend]
    return {
        "parts": ok + nok + failed + aborted,
        "ok": ok, "nok": nok, "errors": failed + aborted, "failed": failed,
        "aborted": aborted, "processing": processing,
        "yield": round(ok / (ok + nok), 6) if ok + nok else None,
        "cycle_s": {
            "n": len(totals),
            "min": min(totals) if totals else None,
            "mean": round(sum(totals) / len(totals), 6) if totals else None,
            "max": max(totals) if totals else None,
        },
        "trend": trend,
        "at": time.time(),
    }


# ---------------------------------------------------------------------- devices
@router.get("/api/v1/dashboard/devices", operation_id="dashboard_devices",
            response_model=models.DeviceStatusList)
async def devices(rig: RigDep, caller: Operator) -> dict:
    """Every device kind: ``fault`` (an active condition names it), ``connected`` (the
    driver holds the device's identity from its last connect), ``disconnected``, or
    ``absent`` (not part of this station)."""
    return rig.status()


# ---------------------------------------------------------------------- simulator scenes
@router.get("/api/v1/dashboard/scenes", operation_id="dashboard_scenes",
            response_model=models.SceneList)
async def scenes(rig: RigDep, settings: SettingsDep, caller: Operator) -> dict:
    """The simulator's scenes (``config/scenes/*.yaml``) with their content, so the page can
    send one back inline with another pose (``PUT /api/v1/sim/part``). Empty in hardware
    mode."""
    if rig.fixture.describe() is None:  # a line: no simulated scenes to offer
        return {"items": [], "mode": settings.mode}
    return {"items": await asyncio.to_thread(_read_scenes, Path(settings.scenes_dir)),
            "mode": settings.mode}


def _read_scenes(folder: Path) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for path in sorted(folder.glob("*.yaml")):
        try:
            body = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as exc:
            out.append({"name": path.stem, "error": f"not valid YAML: {exc}"})
            continue
        if not isinstance(body, dict):
            continue
        out.append({"name": path.stem, "description": body.get("description", ""),
                    "object": (body.get("object") or {}).get("kind"),
                    "defects": len(body.get("defects") or []), "scene": body})
    return out


# ---------------------------------------------------------------------- benchmark charts
@router.get("/api/v1/dashboard/charts", operation_id="dashboard_charts",
            response_model=models.ChartList)
async def charts(caller: Operator) -> dict:
    """PNG charts written by the benchmarks (``bench/out/``, ``docs/``), newest first."""
    found: dict[str, Path] = {}
    for folder in CHART_DIRS:
        if folder.is_dir():
            for p in folder.rglob("*.png"):
                if not p.name.startswith("dashboard-"):  # screenshots of this page, no chart
                    found[p.relative_to(folder).as_posix()] = p
    items: list[dict[str, Any]] = sorted(
        ({"name": name, "title": _title(name), "bytes": p.stat().st_size,
          "modified": p.stat().st_mtime, "url": f"/api/v1/dashboard/charts/{name}"}
         for name, p in found.items()),
        key=lambda c: (-("accuracy" in c["name"] or "speed" in c["name"]), -c["modified"]))
    return {"items": items}


@router.get("/api/v1/dashboard/charts/{name:path}", operation_id="dashboard_chart")
async def chart(name: str, caller: Operator) -> FileResponse:
    if not name.lower().endswith(".png"):
        raise NotFoundError(f"no chart {name!r}", device="dashboard", hint="charts are PNG")
    for folder in reversed(CHART_DIRS):
        try:
            return FileResponse(_inside(folder, name), media_type="image/png")
        except NotFoundError:
            continue
    raise NotFoundError(f"no chart {name!r}", device="dashboard",
                        hint="GET /api/v1/dashboard/charts lists them")


def _title(name: str) -> str:
    return Path(name).stem.replace("_", " ").replace("-", " ").strip().capitalize()

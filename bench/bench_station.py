"""Station end to end: trigger → result stored, per part, through the daemon's own code.

A :class:`station.runtime.Station` in simulator mode (scanner over TCP, PSD means in
the scanner's line stream where the scanner offers it — ``psd_source: auto`` — else
over Modbus TCP; real drivers) runs jobs submitted through the REST API (httpx on
the ASGI app, no sockets for HTTP). Per job the station records the stages
itself: ``acquisition`` (optics and device set-up), ``transfer`` (the streamed
scan with its PSD means, or the PSD's Modbus read-out), ``processing`` (method + decide step in a
worker thread) and ``persistence`` (artifacts + SQLite commit). Sustained
throughput submits a batch back to back, so acquisition of part k+1 overlaps
processing of part k, and divides the batch by its wall time.

Sizes: the headlamp cover of thesis 6.1.3.2 / 6.2.1 (1000 × 1397 points, 3 × 3
bins; ``config/scenes/headlamp-features.yaml``). Quick mode scans 250 lines for PSD
(the first release's Modbus read-out of a full map took tens of seconds);
``--full`` scans all 1000. ``bench_cycle`` compares the stream and Modbus paths.
The render is made once and cached; teaching uses three acquisitions of the
nominal part (per-pixel k·σ), enough to time the per-pixel threshold path.
"""

from __future__ import annotations

import asyncio
import statistics
import tempfile
import time
from pathlib import Path

import httpx
import yaml

from bench._station import wait_ready

SCENE = "headlamp-features"
TOKEN = "bench-admin-token-0123456789"


def _recipe(rid: str, method: str, spatial: tuple[int, int]) -> dict:
    return {
        "id": rid, "method": method,
        "acquisition": {"spatial": list(spatial), "field_mm": [42, 32], "angular": [3, 3],
                        "max_angle_deg": 15, "rays_per_beam": 4, "timeout_s": 600},
        "threshold": {"strategy": "sigma", "k": 6, "per_pixel": True, "floor": 0.05},
        # The cover fills the field and bends light less than one 3×3 bin, so its outline
        # is not in the data: inspect the whole field, design features taught by k·σ.
        "masks": {"object_only": False}, "tolerance": "1/3×0.4",
        "teach": {"parts": [SCENE] * 3},
    }


async def _run(quick: bool) -> list[tuple]:
    from station.app import create_app
    from station.settings import load_settings

    jobs = 3 if quick else 6
    psd_lines = 250 if quick else 1000
    tmp = Path(tempfile.mkdtemp(prefix="bench-station-"))
    recipes = tmp / "recipes"
    recipes.mkdir()
    for r in (_recipe("hl-cmd", "cmd", (1000, 1397)), _recipe("hl-psd", "psd", (psd_lines, 1397))):
        (recipes / f"{r['id']}.yaml").write_text(yaml.safe_dump(r))
    settings = load_settings(tmp / "none.yaml", mode="simulator", var_dir=tmp / "var",
                             recipes_dir=recipes, admin_token=TOKEN,
                             simulator={"scene": SCENE, "devices": ["scanner", "psd"]},
                             jobs={"queue_size": 16, "acquisition_timeout_s": 900})
    app = create_app(settings)
    rows = []
    async with app.router.lifespan_context(app):
        station = app.state.station
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app),
                                     base_url="http://station", timeout=900,
                                     headers={"Authorization": f"Bearer {TOKEN}"}) as c:
            await wait_ready(c)
            for rid, label, size in (("hl-cmd", "CMD", "1000×1397×3×3"),
                                     ("hl-psd", "PSD", f"{psd_lines}×1397×2")):
                r = await c.post(f"/api/v1/recipes/{rid}/prepare", params={"wait": "true",
                                                                           "timeout_s": 3600})
                r.raise_for_status()
                # Warm-up job (first-use costs: caches, page faults), not counted.
                await _job(c, station, rid, "warm-up")
                singles = [await _job(c, station, rid, f"single-{i}") for i in range(jobs)]
                t0 = time.perf_counter()
                ids = []
                for i in range(jobs):
                    r = await c.post("/api/v1/jobs", json={"part_id": f"batch-{i}",
                                                           "recipe_id": rid})
                    r.raise_for_status()
                    ids.append(r.json()["job_id"])
                await station.wait_idle(timeout_s=3600)
                wall = time.perf_counter() - t0
                med = {k: statistics.median(s[k] for s in singles)
                       for k in ("acquisition", "transfer", "processing", "persistence")}
                serial = sum(med.values())
                best = await _best_software_time(station, rid)
                rows.append((label, size, med, serial, jobs * 3600.0 / wall,
                             3600.0 / serial, best))
    return rows


async def _best_software_time(station, rid: str, repeats: int = 5) -> tuple[float, float]:
    """Best-of-``repeats`` processing and persistence of one acquired part, outside the
    job loop: the software's own cost, least disturbed by other load on the machine."""
    import tempfile as _tf

    from station.inspection.methods import get_method
    from station.runtime import process_and_decide
    from station.store import artifacts

    recipe = station.book.get(rid)
    taught = station.book.taught(recipe)
    method = get_method(recipe.method)
    acq = await method.acquire(station.context(taught), recipe)
    proc_best = pers_best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        processed, decision = await asyncio.to_thread(process_and_decide, method, acq, taught,
                                                      recipe)
        t1 = time.perf_counter()
        folder = Path(_tf.mkdtemp(prefix="bench-art-"))
        await asyncio.to_thread(artifacts.write_artifacts, folder, processed.score,
                                decision.mask, decision.labels)
        t2 = time.perf_counter()
        proc_best, pers_best = min(proc_best, t1 - t0), min(pers_best, t2 - t1)
    return proc_best, pers_best


async def _job(c, station, rid: str, part: str) -> dict:
    r = await c.post("/api/v1/jobs", json={"part_id": part, "recipe_id": rid})
    r.raise_for_status()
    await station.wait_idle(timeout_s=3600)
    body = (await c.get(f"/api/v1/results/{r.json()['job_id']}")).json()
    if body["result_state"] != "Completed":
        raise RuntimeError(f"bench job {part} ended {body['result_state']}: {body['content']}")
    return body["content"]["timings_s"]


def run(quick: bool) -> str:
    rows = asyncio.run(_run(quick))
    targets = {"CMD": (0.5, "thesis: 2.6 s CMD processing (6.1.3.2)"),
               "PSD": (0.1, "thesis: 0.054 s Jacobian, 1.2 s acquisition (6.2.1)")}
    out = ["| job | size | acquisition s | transfer s | processing s | persistence s | "
           "processing + persistence s (target) | best of 5: processing + artifacts s | "
           "trigger → stored s | serial parts/h | sustained parts/h (overlap) | thesis |",
           "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for label, size, med, serial, sustained, serial_rate, best in rows:
        target, thesis = targets[label]
        pp = med["processing"] + med["persistence"]
        out.append(
            f"| {label} | {size} | {med['acquisition']:.3f} | {med['transfer']:.3f} | "
            f"{med['processing']:.3f} | {med['persistence']:.3f} | {pp:.3f} (≤ {target}) | "
            f"{best[0]:.3f} + {best[1]:.3f} | "
            f"{serial:.3f} | {serial_rate:.0f} | {sustained:.0f} | {thesis} |")
    return "\n".join(out)

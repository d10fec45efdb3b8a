"""Cycle time at the headlamp size (issue 17): trigger → stored through the REST API.

A :class:`station.runtime.Station` in simulator mode (the scanner over TCP, the
PSD over Modbus TCP, the real drivers) takes jobs for the headlamp cover
(``config/scenes/headlamp-features.yaml``, 1000 × 1397 points, 3 × 3 bins) as a
line's PLC/MES would drive it: a client posts the trigger and polls the result
every 20 ms, and a second client polls ``GET /api/v1/system`` every 50 ms the
whole time; HTTP goes through httpx's ASGI transport into the daemon's own event
loop, so a blocked loop shows in that latency.

Rows:

* PSD trigger → stored with the means in the scanner's LINE stream (protocol 2),
  and with the Modbus fallback (``psd_source: modbus``) in float32 and in the
  16-bit fixed-point map;
* CMD trigger → stored, the serial rate (one part at a time) and the overlapped
  rate (a batch posted back to back: part k+1 is acquired while part k is
  processed);
* the p99 latency of ``GET /api/v1/system`` over all of the above;
* all of it with the scanner and PSD simulators in their own process
  (``simulator.process: true``, the shipped configuration) and, side by side,
  the CMD and latency rows with them in the daemon's process (as before);
* side by side, the PSD Modbus read of the same map by the old path (pymodbus
  client and server, one request at a time) and the new one, driver only.

Medians of the timed jobs after one warm-up job per row (render cache, first-use
costs). Quick mode: 2 timed jobs per row and a 3-part batch; ``--full``: 5 and 6.
The first table gathers the issue's rows, process mode beside in-process, each with
the 1-minute load average when it was measured (the machine is shared: a wall time
is only as good as its load).
"""

from __future__ import annotations

import asyncio
import os
import statistics
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
import yaml

from bench._station import wait_ready

SCENE = "headlamp-features"
TOKEN = "bench-admin-token-0123456789"
SIZE = (1000, 1397)
THESIS_PSD = "1.2 s acquisition + 0.054 s processing = 1.26 s per part (6.2.1)"


def _recipe(rid: str, method: str, **acq) -> dict:
    return {
        "id": rid, "method": method,
        "acquisition": {"spatial": list(SIZE), "field_mm": [42, 32], "angular": [3, 3],
                        "max_angle_deg": 15, "rays_per_beam": 4, "timeout_s": 600, **acq},
        # A fixed threshold: no teaching needed to time the cycle. The cover fills the
        # field, so the recipe gives the outline (masks.part: field) instead of finding it
        # per part (the part finder alone takes seconds at this size; docs/benchmarks.md).
        "threshold": {"strategy": "fixed", "value": 1.0},
        "masks": {"object_only": False, "part": "field"}, "tolerance": "1/3×0.4",
    }


class _SystemPoller:
    """GET /api/v1/system every ``period_s`` in the background; keeps the latencies."""

    def __init__(self, client: httpx.AsyncClient, period_s: float = 0.05) -> None:
        self.client, self.period_s = client, period_s
        self.latencies: list[float] = []
        self._task: asyncio.Task | None = None

    async def _loop(self) -> None:
        while True:
            t0 = time.perf_counter()
            r = await self.client.get("/api/v1/system")
            r.raise_for_status()
            dt = time.perf_counter() - t0
            self.latencies.append(dt)
            await asyncio.sleep(max(0.0, self.period_s - dt))

    def __enter__(self) -> _SystemPoller:
        self._task = asyncio.get_running_loop().create_task(self._loop())
        return self

    def __exit__(self, *exc: object) -> None:
        assert self._task is not None
        self._task.cancel()


async def _trigger(c: httpx.AsyncClient, rid: str, part: str) -> str:
    r = await c.post("/api/v1/jobs", json={"part_id": part, "recipe_id": rid})
    r.raise_for_status()
    return r.json()["job_id"]


async def _stored(c: httpx.AsyncClient, job_id: str, poll_s: float = 0.02) -> dict:
    while True:
        body = (await c.get(f"/api/v1/results/{job_id}")).json()
        if body["result_state"] != "Processing":
            if body["result_state"] != "Completed":
                raise RuntimeError(f"bench job {job_id} ended {body['result_state']}: "
                                   f"{body['content']}")
            return body
        await asyncio.sleep(poll_s)


def _cpu_s(pid: int | None) -> float:
    """CPU seconds (user + system, all threads) a process has used so far."""
    if pid is None:
        return 0.0
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


_CHILD: list[int | None] = [None]  # pid of the simulator process, when there is one


async def _one(c: httpx.AsyncClient, rid: str, part: str
               ) -> tuple[float, dict, float, float, float]:
    """Trigger → stored wall time, stage timings, daemon and simulator-process CPU s, and
    the 1-minute load average when the part was stored."""
    cpu0, child0 = time.process_time(), _cpu_s(_CHILD[0])
    t0 = time.perf_counter()
    body = await _stored(c, await _trigger(c, rid, part))
    wall = time.perf_counter() - t0
    return (wall, body["content"]["timings_s"], time.process_time() - cpu0,
            _cpu_s(_CHILD[0]) - child0, os.getloadavg()[0])


async def _batch(c: httpx.AsyncClient, rid: str, n: int) -> float:
    t0 = time.perf_counter()
    ids = [await _trigger(c, rid, f"batch-{i}") for i in range(n)]
    for job_id in ids:
        await _stored(c, job_id)
    return time.perf_counter() - t0


async def _modbus_side_by_side(lines: int) -> list[tuple[str, float, int]]:
    """Driver-only read of the same ``lines`` × 1397 map: old path against new paths."""
    from drivers.psd import PsdDevice
    from sim.devices.psd import PsdSimulator

    n = SIZE[1]
    w = np.random.default_rng(0).normal(0, 0.01, (lines, n, 2)).astype(np.float32)
    out = []
    for label, server, version, kw in (
        ("old: pymodbus client + server, one request at a time", "pymodbus", 2,
         {"connections": 0}),
        ("map v2: select, then the line's reads, 1 connection × 8 outstanding, float32",
         "fast", 2, {}),
        ("map v3: FC 23 reads pipelined across lines, 8 outstanding, float32", "fast", 3, {}),
        ("map v3: FC 23, 32 outstanding, float32", "fast", 3, {"window": 32}),
        ("map v3: FC 23, 64 outstanding (the simulator bench's), float32", "fast", 3,
         {"window": 64}),
        ("map v3: FC 23, 64 outstanding, 16-bit map", "fast", 3,
         {"window": 64, "data_format": "fixed16"}),
    ):
        sim = PsdSimulator(seed=0, map_version=version)
        dev = PsdDevice.tcp(*await sim.serve_tcp(server=server), timeout_s=5.0, **kw)
        try:
            await dev.connect()
            await dev.arm(lines, n)
            sim.load(w)
            t0 = time.perf_counter()
            await dev.read_means(lines, n, timeout_s=900)
            out.append((label, time.perf_counter() - t0, dev.requests))
        finally:
            await dev.close()
            await sim.close()
    return out


async def _run(quick: bool, process: bool) -> dict:
    from station.app import create_app
    from station.settings import load_settings

    timed = 2 if quick else 5
    batch = 3 if quick else 6
    tmp = Path(tempfile.mkdtemp(prefix="bench-cycle-"))
    recipes = tmp / "recipes"
    recipes.mkdir()
    for r in (_recipe("hl-psd-stream", "psd", psd_source="stream"),
              _recipe("hl-psd-modbus", "psd", psd_source="modbus"),
              _recipe("hl-cmd", "cmd")):
        (recipes / f"{r['id']}.yaml").write_text(yaml.safe_dump(r))
    settings = load_settings(tmp / "none.yaml", mode="simulator", var_dir=tmp / "var",
                             recipes_dir=recipes, admin_token=TOKEN,
                             simulator={"scene": SCENE, "devices": ["scanner", "psd"],
                                        "process": process},
                             jobs={"queue_size": 16, "acquisition_timeout_s": 900})
    app = create_app(settings)
    res: dict = {"rows": {}, "load": os.getloadavg()}
    async with app.router.lifespan_context(app):
        station = app.state.station
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app),
                                     base_url="http://station", timeout=900,
                                     headers={"Authorization": f"Bearer {TOKEN}"}) as c:
            await wait_ready(c)
            # The simulator process starts with the devices, once the daemon is up.
            _CHILD[0] = getattr(station.bench, "child_pid", None)
            for rid in ("hl-psd-stream", "hl-psd-modbus", "hl-cmd"):
                r = await c.post(f"/api/v1/recipes/{rid}/prepare",
                                 params={"wait": "true", "timeout_s": 3600})
                r.raise_for_status()
            # Warm-up (renders the part once into the cache, loads kernels), not timed.
            for rid in ("hl-psd-stream", "hl-cmd") if process else ("hl-cmd",):
                await _one(c, rid, "warm-up")
            with _SystemPoller(c) as poller:
                psd = station.devices["psd"]
                psd_rows = (("PSD, LINE stream", "hl-psd-stream", "float32"),
                            ("PSD, Modbus float32", "hl-psd-modbus", "float32"),
                            ("PSD, Modbus 16-bit", "hl-psd-modbus", "fixed16"))
                for label, rid, fmt in psd_rows if process else ():
                    psd.data_format = fmt
                    runs = [await _one(c, rid, f"{rid}-{i}") for i in range(timed)]
                    res["rows"][label] = runs
                psd.data_format = "float32"
                res["psd_latencies"] = list(poller.latencies)
                poller.latencies.clear()
                res["rows"]["CMD"] = [await _one(c, "hl-cmd", f"cmd-{i}")
                                      for i in range(timed)]
                res["cmd_batch"] = (batch, await _batch(c, "hl-cmd", batch), os.getloadavg()[0])
                res["system_latencies"] = list(poller.latencies)
    if process:
        res["modbus_lines"] = 100 if quick else 1000
        res["modbus"] = await _modbus_side_by_side(res["modbus_lines"])
    res["load_after"] = os.getloadavg()
    return res


def run(quick: bool) -> str:
    new = asyncio.run(_run(quick, process=True))
    old = asyncio.run(_run(quick, process=False))
    return "\n".join([
        "### issue 17 rows (headlamp 1000 × 1397, quick mode)", "", _summary(new, old), "",
        "### simulators in their own process (`simulator.process: true`)", "",
        _table(new), "",
        "### simulators in the daemon's process (as before), CMD and latency only", "",
        _table(old)])


def _p99(res: dict, key: str) -> str:
    lat = np.asarray(res.get(key) or [np.nan]) * 1000
    return f"{np.percentile(lat, 99):.1f}"


def _summary(new: dict, old: dict) -> str:
    """The rows the issue asks for, process mode beside in-process, with the load."""

    def med(res: dict, label: str) -> tuple[float, float]:
        runs = res["rows"][label]
        return (statistics.median(r[0] for r in runs), statistics.median(r[4] for r in runs))

    def rates(res: dict) -> tuple[float, float, float]:
        n, wall, load = res["cmd_batch"]
        return 3600.0 / med(res, "CMD")[0], n * 3600.0 / wall, load

    out = ["| row | simulators in their own process | in the daemon's process | target "
           "| thesis |", "|---|---:|---:|---|---|"]
    psd, psd_load = med(new, "PSD, LINE stream")
    out.append(f"| PSD trigger → stored (LINE stream) | {psd:.3f} s (load {psd_load:.1f}) | — "
               f"| ≤ 0.5 s | {THESIS_PSD} |")
    (cn, ln), (co, lo) = med(new, "CMD"), med(old, "CMD")
    out.append(f"| CMD trigger → stored | {cn:.3f} s (load {ln:.1f}) | {co:.3f} s (load "
               f"{lo:.1f}) | process ≤ in-process | 2.6 s CMD processing alone (6.1.3.2) |")
    (sn, on, bn), (so, oo, bo) = rates(new), rates(old)
    out.append(f"| CMD serial parts/h | {sn:.0f} | {so:.0f} | — | — |")
    out.append(f"| CMD overlapped parts/h | {on:.0f} (load {bn:.1f}) | {oo:.0f} (load {bo:.1f}) "
               "| — | — |")
    out.append(f"| overlapped / serial | {on / sn:.2f}× | {oo / so:.2f}× | ≥ 1.3× | — |")
    out.append(f"| `GET /api/v1/system` p99 during CMD jobs | {_p99(new, 'system_latencies')} ms "
               f"| {_p99(old, 'system_latencies')} ms | ≤ 50 ms | — |")
    out.append(f"| `GET /api/v1/system` p99 during PSD jobs | {_p99(new, 'psd_latencies')} ms "
               "| — | ≤ 50 ms | — |")
    return "\n".join(out)


def _table(res: dict) -> str:
    rows = res["rows"]
    out = [f"load average before {res['load'][0]:.1f} / after {res['load_after'][0]:.1f} "
           f"(1 min) on {os.cpu_count()} cores", "",
           "| row | trigger → stored s (median) | acquisition s | transfer s | processing s | "
           "persistence s | daemon CPU s / part | simulator-process CPU s / part | load | "
           "target | thesis |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---|"]
    targets = {"PSD, LINE stream": "≤ 0.5 s", "PSD, Modbus float32": "≤ 3 s",
               "PSD, Modbus 16-bit": "≤ 3 s", "CMD": "—"}
    thesis = {"CMD": "2.6 s CMD processing (6.1.3.2)"}
    medians = {}
    for label, runs in rows.items():
        wall = statistics.median(r[0] for r in runs)
        medians[label] = wall
        st = {k: statistics.median(r[1].get(k, 0.0) for r in runs)
              for k in ("acquisition", "transfer", "processing", "persistence")}
        cpu = statistics.median(r[2] for r in runs)
        child = statistics.median(r[3] for r in runs)
        load = statistics.median(r[4] for r in runs)
        out.append(f"| {label} | {wall:.3f} | {st['acquisition']:.3f} | {st['transfer']:.3f} | "
                   f"{st['processing']:.3f} | {st['persistence']:.3f} | {cpu:.2f} | "
                   f"{child:.2f} | {load:.1f} | {targets[label]} | "
                   f"{thesis.get(label, THESIS_PSD)} |")
    n, wall, _load = res["cmd_batch"]
    serial = 3600.0 / medians["CMD"]
    overlapped = n * 3600.0 / wall
    out += ["", "| throughput / latency | value | target |", "|---|---:|---|",
            f"| CMD serial parts/h (3600 / median trigger → stored) | {serial:.0f} | — |",
            f"| CMD overlapped parts/h ({n} parts posted back to back) | {overlapped:.0f} | — |",
            f"| overlapped / serial | {overlapped / serial:.2f}× | ≥ 1.3× |"]
    for what, key in (("during the CMD jobs", "system_latencies"),
                      ("during the PSD jobs", "psd_latencies")):
        if not res.get(key):
            continue
        lat = np.asarray(res[key]) * 1000
        out.append(f"| `GET /api/v1/system` {what}: p50 / p99 / max ms ({lat.size} requests, "
                   f"one every 50 ms when the loop serves them) "
                   f"| {np.percentile(lat, 50):.1f} / {np.percentile(lat, 99):.1f} / "
                   f"{lat.max():.1f} | p99 ≤ 50 ms |")
    if "modbus" not in res:
        return "\n".join(out)
    base = res["modbus"][0][1]
    out += ["", f"| PSD Modbus read of one {res['modbus_lines']}×{SIZE[1]} map, driver only "
            "| s | requests | × old |",
            "|---|---:|---:|---:|"]
    for label, seconds, requests in res["modbus"]:
        out.append(f"| {label} | {seconds:.3f} | {requests} | {base / seconds:.1f} |")
    return "\n".join(out)

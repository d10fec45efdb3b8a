"""Soak: thousands of jobs against a real ``station serve`` process, with seeded device
faults, kill -9/restart cycles and a webhook receiver that is sometimes down.

    python -m bench.soak [--jobs 5000] [--cycles 20] [--fault-rate 0.02] [--seed 0]
    make soak [SOAK_ARGS="--jobs 500 --cycles 5"]

Each cycle starts ``station serve`` (simulator mode, 127.0.0.1, a fresh port, the same
``var_dir``), submits its share of jobs from 4 client threads (each with an
``Idempotency-Key``; a 503 waits ``Retry-After``, a 409 in Error resets the station),
and ends with ``kill -9`` at a seeded point while jobs are queued and in flight (the last
cycle stops with SIGTERM instead). A request whose answer was lost to the kill is sent
again with the same key in the next cycle, so "accepted" means "a 202 was received".
An SSE client follows ``ResultReady`` throughout, resuming with ``Last-Event-ID`` after
every restart; the local webhook receiver is up, answering 503, or not listening, by a
seeded schedule. A final start drains the outbox, then the checks run:

- every accepted job has exactly one final result (not ``Processing``) and exactly one
  ``ResultReady`` in the results database, on the SSE stream and (by ``webhook-id``) at
  the receiver — or its delivery is dead-lettered;
- RSS of each station process grows less than ``--rss-limit-mb`` from its warm-up point
  (``--warmup`` of its jobs) to its end;
- ``PRAGMA integrity_check`` is ok.

Then the issue-27 reproducers run against a fresh station (:mod:`bench.soak_hostile`:
revocation with an open SSE stream and an open OPC UA session, lockout from another
client on REST and OPC UA, 1 000 idle OPC UA connections, Modbus FC 6, a flood of scene
bodies, concurrent replays, a full disk) with ``/health`` p99 under each; their table
follows (``--hostile-only``: these alone; ``--only opcua``: a subset; ``--no-hostile``:
without them).

Prints a table and writes ``bench/out/soak.json``; exits 1 when a check fails. Not part
of ``make test`` (it runs for minutes to an hour).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import httpx
import yaml

ROOT = Path(__file__).resolve().parent.parent
ADMIN = "soak-admin-token-" + "0123456789abcdef"
H = {"Authorization": f"Bearer {ADMIN}"}

LENS = {"name": "soak-ok",
        "object": {"kind": "lens", "diameter_mm": 12.0, "center_thickness_mm": 3.0,
                   "front_radius_mm": 30.0, "back_radius_mm": -30.0, "ior": 1.5}}
BUBBLE = {**LENS, "name": "soak-bubble",
          "defects": [{"kind": "bubble", "center_mm": [1.5, -1.0, 0.0], "radius_mm": 0.4}]}
#: The fastest small recipe: 32×32 beams × 3×3 bins, robust k·MAD (no teach parts).
RECIPE = {"id": "soak", "method": "cmd", "description": "soak: smallest scanner recipe",
          "acquisition": {"spatial": [32, 32], "angular": [3, 3], "field_mm": [16, 16],
                          "timeout_s": 30},
          "threshold": {"strategy": "mad", "k": 6}, "masks": {"edge_margin_mm": 1.0},
          "tolerance": "1/2×0.25"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ------------------------------------------------------------------ webhook receiver
class Receiver:
    """A local MES stand-in: ``up`` (204), ``503`` (answers 503) or ``down`` (not listening)."""

    def __init__(self) -> None:
        self.port = _free_port()
        self.mode = "up"
        self.got: dict[str, set[str]] = defaultdict(set)  # job_id -> webhook-ids
        self.posts = 0
        self._lock = threading.Lock()
        self._server: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    def _handler(self):
        rec = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                body = self.rfile.read(int(self.headers.get("content-length", 0)))
                if rec.mode == "503":
                    self.send_response(503)
                    self.end_headers()
                    return
                data = json.loads(body)
                with rec._lock:
                    rec.posts += 1
                    rec.got[data["data"]["job_id"]].add(self.headers["webhook-id"])
                self.send_response(204)
                self.end_headers()

            def log_message(self, *a: Any) -> None:
                pass

        return Handler

    def set_mode(self, mode: str) -> None:
        if mode == "down" and self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None
        elif mode != "down" and self._server is None:
            ThreadingHTTPServer.allow_reuse_address = True
            self._server = ThreadingHTTPServer(("127.0.0.1", self.port), self._handler())
            self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
            self._thread.start()
        self.mode = mode

    def close(self) -> None:
        self.set_mode("down")


# ------------------------------------------------------------------ SSE follower
class SseFollower(threading.Thread):
    """Follows ``ResultReady`` across restarts with ``Last-Event-ID``."""

    def __init__(self) -> None:
        super().__init__(daemon=True, name="sse")
        self.base: str | None = None
        self.last_id = 0
        self.ids: dict[str, set[int]] = defaultdict(set)  # job_id -> event ids
        self.reconnects = 0
        self.stop = threading.Event()
        self._lock = threading.Lock()

    def run(self) -> None:
        while not self.stop.is_set():
            base = self.base
            if base is None:
                time.sleep(0.1)
                continue
            try:
                headers = {**H, "Last-Event-ID": str(self.last_id)} if self.last_id else H
                with httpx.Client(timeout=httpx.Timeout(5.0, read=20.0)) as c, c.stream(
                        "GET", f"{base}/api/v1/events",
                        params={"types": "ResultReady", "heartbeat_s": 2},
                        headers=headers) as r:
                    if r.status_code != 200:
                        raise httpx.TransportError(f"HTTP {r.status_code}")
                    eid = None
                    for line in r.iter_lines():
                        if self.stop.is_set():
                            return
                        if line.startswith("id: "):
                            eid = int(line[4:])
                        elif line.startswith("data: ") and eid is not None:
                            data = json.loads(line[6:])
                            with self._lock:
                                self.ids[data["job_id"]].add(eid)
                                self.last_id = max(self.last_id, eid)
            except (httpx.HTTPError, OSError, ValueError):
                pass
            self.reconnects += 1
            time.sleep(0.2)


# ------------------------------------------------------------------ the station process
class StationProcess:
    def __init__(self, config: Path, log: Path) -> None:
        self.port = _free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        env = {**os.environ, "STATION_ADMIN_TOKEN": ADMIN, "PYTHONUNBUFFERED": "1"}
        self._log = open(log, "ab")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "station.cli", "serve", "--config", str(config),
             "--port", str(self.port)],
            cwd=ROOT, env=env, stdout=self._log, stderr=subprocess.STDOUT,
            start_new_session=True)  # its own group: simulator children go with it
        self.rss: list[tuple[int, float]] = []  # (jobs accepted by this process, MB)

    def wait_ready(self, timeout_s: float = 300.0) -> None:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            if self.proc.poll() is not None:
                raise RuntimeError(f"station exited with {self.proc.returncode} (see log)")
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(f"{self.base}/ready", timeout=2).status_code == 200:
                    return
            time.sleep(0.2)
        raise RuntimeError("station not ready in time")

    def _tree(self) -> list[int]:
        """The station's pid and its descendants (simulator child processes)."""
        out, todo = [], [self.proc.pid]
        while todo:
            pid = todo.pop()
            out.append(pid)
            with contextlib.suppress(OSError):
                for task in Path(f"/proc/{pid}/task").iterdir():
                    todo += [int(c) for c in (task / "children").read_text().split()]
        return out

    def rss_mb(self) -> float | None:
        """RSS of the station and its child processes together."""
        total = None
        for pid in self._tree():
            with contextlib.suppress(OSError):
                for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                    if line.startswith("VmRSS:"):
                        total = (total or 0.0) + int(line.split()[1]) / 1024
        return total

    def _reap_group(self) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGKILL)  # leftovers of its group, if any

    def kill9(self) -> None:
        self.proc.send_signal(signal.SIGKILL)  # the daemon only, as a crash would
        self.proc.wait(30)
        time.sleep(0.5)
        self._reap_group()
        self._log.close()

    def terminate(self, timeout_s: float = 60.0) -> float:
        t0 = time.monotonic()
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(30)
        took = time.monotonic() - t0
        self._reap_group()
        self._log.close()
        return took


# ------------------------------------------------------------------ the soak
class Soak:
    def __init__(self, args: argparse.Namespace, work: Path) -> None:
        self.args = args
        self.work = work
        self.rng = random.Random(args.seed)
        self.receiver = Receiver()
        self.sse = SseFollower()
        self.accepted: dict[int, str] = {}  # submission index -> job_id
        self.next_index = 0
        self.retry: list[int] = []  # indices whose answer was lost (same key again)
        self.counts: dict[str, int] = defaultdict(int)
        self._lock = threading.Lock()
        self.config = self._write_config()
        self.processes: list[dict[str, Any]] = []

    def _write_config(self) -> Path:
        w = self.work
        (w / "scenes").mkdir()
        (w / "recipes").mkdir()
        for scene in (LENS, BUBBLE):
            (w / "scenes" / f"{scene['name']}.yaml").write_text(yaml.safe_dump(scene))
        recipe = {**RECIPE, "acquisition": {**RECIPE["acquisition"],
                                            "spatial": [self.args.spatial] * 2,
                                            "angular": [self.args.angular] * 2}}
        (w / "recipes" / "soak.yaml").write_text(yaml.safe_dump(recipe, allow_unicode=True))
        cfg = {
            "mode": "simulator", "host": "127.0.0.1", "var_dir": str(w / "var"),
            "recipes_dir": str(w / "recipes"), "scenes_dir": str(w / "scenes"),
            "warm_kernels": False,
            "simulator": {"scene": "soak-ok", "seed": self.args.seed,
                          "devices": ["scanner", "psd"], "process": self.args.sim_process,
                          "faults": {"rate": self.args.fault_rate,
                                     "kinds": ["error", "drop", "corrupt", "disconnect"],
                                     "seed": self.args.seed}},
            "jobs": {"queue_size": 8, "retry_after_s": 1, "acquisition_timeout_s": 30},
            "store": {"save_images": False},
            "webhooks": [{"url": f"http://127.0.0.1:{self.receiver.port}/hook",
                          "secret": "soak-secret-0123", "events": ["ResultReady"],
                          "max_attempts": self.args.webhook_attempts, "backoff_s": 0.2,
                          "backoff_max_s": 2.0, "timeout_s": 2.0, "drain_s": 2.0}],
        }
        path = w / "station.yaml"
        path.write_text(yaml.safe_dump(cfg))
        return path

    # -- clients
    def _take(self, limit: int) -> int | None:
        with self._lock:
            if self.retry:
                return self.retry.pop()
            if self.next_index >= limit:
                return None
            self.next_index += 1
            return self.next_index - 1

    def _client(self, base: str, limit: int, stop: threading.Event, alive) -> None:
        with httpx.Client(base_url=base, headers=H, timeout=10.0) as c:
            while not stop.is_set():
                i = self._take(limit)
                if i is None:
                    return
                try:
                    self._submit(c, i, stop, alive)
                finally:
                    if i not in self.accepted:
                        with self._lock:
                            if i not in self.retry:
                                self.retry.append(i)  # not accepted yet: same key later
                if stop.is_set():
                    return

    def _submit(self, c: httpx.Client, i: int, stop: threading.Event, alive) -> None:
        while not stop.is_set():
            try:
                r = c.post("/api/v1/jobs", json={"part_id": f"soak-{i}",
                                                 "recipe_id": "soak"},
                           headers={"Idempotency-Key": f"soak-key-{i}"})
            except httpx.HTTPError:
                with self._lock:
                    self.counts["lost_answers"] += 1
                if alive() and not stop.is_set():
                    time.sleep(0.5)  # a slow answer: the same key again, now
                    continue
                return  # station gone: the same key in the next cycle
            if r.status_code == 202:
                with self._lock:
                    self.accepted[i] = r.json()["job_id"]
                    self.counts["replayed" if r.json()["replayed"] else "created"] += 1
                break
            self.counts[f"http_{r.status_code}"] += 1
            if r.status_code == 503:
                time.sleep(min(0.5, float(r.headers.get("Retry-After", 1))))
            elif r.status_code == 409:  # Error after a device fault: reset
                with contextlib.suppress(httpx.HTTPError):
                    if c.post("/api/v1/system/reset").status_code == 200:
                        self.counts["resets"] += 1
                time.sleep(0.1)
            else:
                raise RuntimeError(f"unexpected {r.status_code}: {r.text[:300]}")

    # -- one cycle
    def cycle(self, k: int, limit: int, last: bool) -> None:
        a = self.args
        mode = self.rng.choices(["up", "503", "down"], weights=[6, 2, 2])[0]
        self.receiver.set_mode(mode)
        st = StationProcess(self.config, self.work / "station.log")
        st.wait_ready()
        self.sse.base = st.base
        with httpx.Client(base_url=st.base, headers=H, timeout=60.0) as c:
            if k == 0:
                r = c.post("/api/v1/recipes/soak/prepare", params={"wait": "true"})
                if r.status_code not in (200, 202):
                    raise RuntimeError(f"prepare: {r.status_code} {r.text[:300]}")
            c.put("/api/v1/sim/part", json={"scene": "soak-bubble" if k % 2 else "soak-ok"})
            if c.get("/api/v1/system").json()["state"] in ("Error", "Halted"):
                c.post("/api/v1/system/reset")
        start_accepted = len(self.accepted)
        share = limit - start_accepted
        kill_after = share if last else max(1, int(share * self.rng.uniform(0.3, 1.0)))
        stop = threading.Event()
        alive = lambda: st.proc.poll() is None  # noqa: E731
        clients = [threading.Thread(target=self._client, args=(st.base, limit, stop, alive),
                                    daemon=True) for _ in range(4)]
        for t in clients:
            t.start()
        flip_at = self.rng.uniform(0.2, 0.8) * kill_after
        t0 = time.monotonic()
        while True:
            n = len(self.accepted) - start_accepted
            rss = st.rss_mb()
            if rss is not None:
                st.rss.append((n, rss))
            if n >= flip_at and self.receiver.mode == mode:  # the receiver changes mid-cycle
                self.receiver.set_mode(self.rng.choice(["up", "503", "down"]))
            if n >= kill_after or not any(t.is_alive() for t in clients):
                break
            if time.monotonic() - t0 > a.cycle_timeout_s:
                raise RuntimeError(f"cycle {k}: stuck at {n} of {kill_after} accepted")
            time.sleep(0.25)
        info = {"cycle": k, "accepted": len(self.accepted) - start_accepted,
                "receiver": mode, "seconds": round(time.monotonic() - t0, 1)}
        if last:
            for t in clients:
                t.join(600)
            while self.retry:  # answers lost to earlier kills, not yet sent again
                self._client(st.base, limit, stop, alive)
            with httpx.Client(base_url=st.base, headers=H, timeout=10.0) as c:
                with contextlib.suppress(TimeoutError, httpx.HTTPError):
                    self._wait_idle(c, 120)
            info["stop"] = "SIGTERM"
            info["stop_s"] = round(st.terminate(), 2)
        else:
            time.sleep(self.rng.uniform(0.0, 0.3))
            st.kill9()
            info["stop"] = "kill -9"
        stop.set()
        for t in clients:
            t.join(30)
        info["rss"] = st.rss
        self.processes.append(info)

    @staticmethod
    def _wait_idle(c: httpx.Client, timeout_s: float) -> None:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            s = c.get("/api/v1/system").json()
            if not s["in_flight"] and s["queue"]["depth"] == 0:
                return
            time.sleep(0.2)
        raise TimeoutError

    # -- the final start: drain, collect
    def verify(self) -> dict[str, Any]:
        self.receiver.set_mode("up")
        st = StationProcess(self.config, self.work / "station.log")
        st.wait_ready()
        self.sse.base = st.base
        out: dict[str, Any] = {}
        with httpx.Client(base_url=st.base, headers=H, timeout=30.0) as c:
            t0 = time.monotonic()
            while time.monotonic() - t0 < 300:
                hooks = c.get("/api/v1/webhooks").json()["items"]
                if all(h["pending"] == 0 for h in hooks):
                    break
                time.sleep(0.5)
            out["outbox"] = hooks
            results: dict[str, str] = {}
            for job_id in self.accepted.values():
                r = c.get(f"/api/v1/results/{job_id}")
                results[job_id] = r.json()["result_state"] if r.status_code == 200 else "missing"
            dead: set[str] = set()
            before = None
            while True:
                params: dict[str, Any] = {"state": "dead", "limit": 1000}
                if before:
                    params["before"] = before
                items = c.get("/api/v1/webhooks/deliveries", params=params).json()["items"]
                dead |= {d["job_id"] for d in items}
                if len(items) < 1000:
                    break
                before = min(d["id"] for d in items)
            # Let the SSE follower catch up (it replays from the database).
            t0 = time.monotonic()
            want = set(self.accepted.values())
            while time.monotonic() - t0 < 60 and not want <= set(self.sse.ids):
                time.sleep(0.2)
        out["stop_s"] = round(st.terminate(), 2)
        out["results"], out["dead"] = results, dead
        db = sqlite3.connect(self.work / "var" / "station.db")
        try:
            out["integrity"] = db.execute("PRAGMA integrity_check").fetchone()[0]
            out["db_events"] = dict(db.execute(
                "SELECT job_id, COUNT(*) FROM events WHERE type='ResultReady' GROUP BY job_id"
            ).fetchall())
        finally:
            db.close()
        return out

    def run(self) -> dict[str, Any]:
        a = self.args
        self.sse.start()
        t0 = time.monotonic()
        try:
            for k in range(a.cycles):
                limit = round(a.jobs * (k + 1) / a.cycles)
                self.cycle(k, limit, last=(k == a.cycles - 1))
                print(f"cycle {k + 1}/{a.cycles}: {self.processes[-1]['accepted']} accepted, "
                      f"{self.processes[-1]['stop']}, receiver {self.processes[-1]['receiver']}",
                      flush=True)
            final = self.verify()
        finally:
            self.sse.stop.set()
            self.receiver.close()
        return self._report(final, time.monotonic() - t0)

    def _report(self, f: dict[str, Any], wall: float) -> dict[str, Any]:
        a = self.args
        jobs = set(self.accepted.values())
        states: dict[str, int] = defaultdict(int)
        for s in f["results"].values():
            states[s] += 1
        not_final = [j for j, s in f["results"].items() if s in ("Processing", "missing")]
        db_bad = [j for j in jobs if f["db_events"].get(j, 0) != 1]
        sse_bad = [j for j in jobs if len(self.sse.ids.get(j, ())) != 1]
        hook_dup = [j for j in jobs if len(self.receiver.got.get(j, ())) > 1]
        hook_lost = [j for j in jobs if not self.receiver.got.get(j) and j not in f["dead"]]
        growth = []
        for p in self.processes:
            rss = p["rss"]
            if not rss:
                continue
            n_end = rss[-1][0]
            warm = [mb for n, mb in rss if n >= a.warmup * n_end]
            if n_end >= 20 and warm:
                growth.append(round(max(warm) - warm[0], 1))
        rep = {
            "size": {"jobs": a.jobs, "cycles": a.cycles, "fault_rate": a.fault_rate,
                     "sim_process": a.sim_process,
                     "seed": a.seed,
                     "recipe": f"cmd {a.spatial}×{a.spatial}×{a.angular}×{a.angular}, k·MAD"},
            "wall_s": round(wall, 1),
            "accepted": len(jobs),
            "never_accepted": a.jobs - len(self.accepted),
            "result_states": dict(states),
            "lost_results": len(not_final),
            "result_ready_db_not_one": len(db_bad),
            "result_ready_sse_not_one": len(sse_bad),
            "webhook_delivered": sum(1 for j in jobs if self.receiver.got.get(j)),
            "webhook_dead": len(f["dead"] & jobs),
            "webhook_lost": len(hook_lost),
            "webhook_distinct_ids_gt_one": len(hook_dup),
            "webhook_posts": self.receiver.posts,
            "client_counts": dict(self.counts),
            "sse_reconnects": self.sse.reconnects,
            "rss_growth_mb_per_process": growth,
            "rss_growth_mb_max": max(growth) if growth else None,
            "rss_mb_range": [round(min(mb for p in self.processes for _, mb in p["rss"]), 1),
                             round(max(mb for p in self.processes for _, mb in p["rss"]), 1)],
            "graceful_stop_s": [p.get("stop_s") for p in self.processes if "stop_s" in p]
            + [f["stop_s"]],
            "integrity": f["integrity"],
            "processes": [{k: v for k, v in p.items() if k != "rss"}
                          | {"rss_samples_jobs_mb": p["rss"][:: max(1, len(p["rss"]) // 40)]}
                          for p in self.processes],
            "outbox_after_drain": f["outbox"],
            "examples": {"not_final": not_final[:5], "db": db_bad[:5], "sse": sse_bad[:5],
                         "webhook_lost": hook_lost[:5]},
        }
        rep["ok"] = (rep["never_accepted"] == 0 and not not_final and not db_bad
                     and not sse_bad and not hook_lost
                     and not hook_dup and rep["integrity"] == "ok"
                     and (rep["rss_growth_mb_max"] or 0) < a.rss_limit_mb)
        return rep


def _table(r: dict[str, Any]) -> str:
    rows = [
        ("jobs accepted (202) / never accepted", f"{r['accepted']} / {r['never_accepted']}"),
        ("submissions answered again after a lost answer (same key)",
         r["client_counts"].get("replayed", 0)),
        ("crash/restart cycles (kill -9)", r["size"]["cycles"] - 1),
        ("result states", ", ".join(f"{k} {v}" for k, v in sorted(r["result_states"].items()))),
        ("lost results (missing / still Processing)", r["lost_results"]),
        ("jobs without exactly one ResultReady (DB)", r["result_ready_db_not_one"]),
        ("jobs without exactly one ResultReady (SSE)", r["result_ready_sse_not_one"]),
        ("webhooks delivered / dead-lettered / lost", f"{r['webhook_delivered']} / "
         f"{r['webhook_dead']} / {r['webhook_lost']}"),
        ("jobs with >1 distinct webhook-id", r["webhook_distinct_ids_gt_one"]),
        ("RSS growth after warm-up, max per process (MB)", r["rss_growth_mb_max"]),
        ("RSS range (MB)", r["rss_mb_range"]),
        ("graceful stops (s)", r["graceful_stop_s"]),
        ("SQLite integrity_check", r["integrity"]),
        ("wall time (s)", r["wall_s"]),
    ]
    w = max(len(k) for k, _ in rows)
    lines = [f"| {'check'.ljust(w)} | value |", f"|{'-' * (w + 2)}|-------|"]
    lines += [f"| {k.ljust(w)} | {v} |" for k, v in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.soak", description=__doc__.split("\n")[0])
    p.add_argument("--jobs", type=int, default=5000)
    p.add_argument("--cycles", type=int, default=20, help="station runs; all but the last "
                   "end with kill -9")
    p.add_argument("--fault-rate", type=float, default=0.02, help="scanner fault per scan")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--webhook-attempts", type=int, default=8)
    p.add_argument("--spatial", type=int, default=32, help="beams per side of the recipe "
                   "(bigger: more memory per job, so a per-job leak shows sooner)")
    p.add_argument("--angular", type=int, default=3, help="detector bins per side")
    p.add_argument("--sim-process", action="store_true",
                   help="simulators in a child process (simulator.process); RSS counts both")
    p.add_argument("--warmup", type=float, default=0.3,
                   help="fraction of a process's jobs before its RSS baseline")
    p.add_argument("--rss-limit-mb", type=float, default=50.0)
    p.add_argument("--cycle-timeout-s", type=float, default=1800.0)
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "soak.json")
    p.add_argument("--keep", action="store_true", help="keep the work folder (var/, log)")
    p.add_argument("--hostile-only", action="store_true",
                   help="only the issue-27 reproducers (bench/soak_hostile.py)")
    p.add_argument("--no-hostile", action="store_true",
                   help="only the kill -9 soak, without the issue-27 reproducers")
    p.add_argument("--only", default=None, metavar="NAMES",
                   help="with --hostile-only: the reproducers whose names start with one "
                   "of these comma-separated prefixes (e.g. opcua)")
    a = p.parse_args(argv)
    if a.only:
        a.hostile_only = True
    if a.jobs < 1 or a.cycles < 1:
        p.error("--jobs and --cycles must be >= 1")
    work = Path(tempfile.mkdtemp(prefix="station-soak-"))
    what = ("issue-27 reproducers only" if a.hostile_only else
            f"{a.jobs} jobs, {a.cycles} cycles, fault rate {a.fault_rate}, seed {a.seed}")
    print(f"soak: {what}; work folder {work}", flush=True)
    soak = Soak(a, work)
    rep: dict[str, Any] = {"ok": True}
    if not a.hostile_only:
        rep = soak.run()
    if not a.no_hostile:
        from bench.soak_hostile import hostile_table, run_hostile

        rep["hostile"] = run_hostile(work, soak.config, StationProcess, H, _free_port,
                                     only=a.only)
        rep["ok"] = rep["ok"] and rep["hostile"]["ok"]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(rep, indent=2, default=list))
    if not a.hostile_only:
        print(_table(rep))
    if not a.no_hostile:
        print("\nissue 27 reproducers:\n" + hostile_table(rep["hostile"]))
    print(f"\nsoak {'PASSED' if rep['ok'] else 'FAILED'} (details in {a.out})")
    if not a.keep:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
    return 0 if rep["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())

"""Simulator mode with the scanner and PSD simulators in a child process (sim/process.py)."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from sim.process import ProcessBench
from station.app import create_app
from tests.station.conftest import client_for, wait_result


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return "\nState:\tZ" in f.read()  # a zombie has ended
    except FileNotFoundError:
        return True


async def _job(c, recipe, part):
    r = await c.post("/api/v1/jobs", json={"part_id": part, "recipe_id": recipe})
    assert r.status_code == 202, r.text
    return await wait_result(c, r.json()["job_id"], timeout_s=60)


async def test_station_runs_jobs_against_simulators_in_their_own_process(sim_settings):
    settings = sim_settings(simulator={"scene": "lens-small-ok", "devices": ["scanner", "psd"],
                                       "process": True})
    app = create_app(settings)
    async with client_for(app) as c:
        bench = app.state.station.bench
        assert isinstance(bench, ProcessBench)
        pid = bench.child_pid
        assert pid and pid != os.getpid() and not _gone(pid)
        assert bench.scanner_sim is None and bench.psd_sim is None  # nothing in-process
        for recipe in ("cmd-small", "psd-small"):
            r = await c.post(f"/api/v1/recipes/{recipe}/prepare", params={"wait": "true"})
            assert r.status_code == 200, r.text
            res = await _job(c, recipe, f"p-{recipe}")
            assert res["result_state"] == "Completed", res
            assert res["content"]["verdict"] == "OK", res["content"]
        state = await bench.device_state()
        assert state["scans"] >= 2 and state["laser_on"] is False
        # Faults still reach the simulator, and the laser goes off in the other process.
        await bench.inject_fault_async("scanner", "error", line=10)
        assert bench.inject_fault("scanner", "stall", line=1, seconds=0.01).kind == "stall"
        with pytest.raises(ValueError, match="unknown scanner fault"):
            await bench.inject_fault_async("scanner", "fire", line=1)
        res = await _job(c, "cmd-small", "p-fault")
        assert res["result_state"] == "Failed" and "LASER_FAULT" in res["content"]["reason"]
        assert (await bench.device_state())["laser_on"] is False
        # A bad scene is refused in the daemon, the placed part kept.
        r = await c.put("/api/v1/sim/part", json={"scene": "no-such-scene"})
        assert r.status_code == 422
    # The lifespan ended it.
    for _ in range(100):
        if _gone(pid):
            break
        await asyncio.sleep(0.05)
    assert _gone(pid)


def test_no_orphan_when_the_daemon_is_killed(tmp_path):
    script = textwrap.dedent("""
        import asyncio, sys
        from sim.process import ProcessBench

        async def main():
            bench = ProcessBench(devices=("scanner", "psd"))
            await bench.start()
            print(bench.child_pid, flush=True)
            await asyncio.sleep(600)

        asyncio.run(main())
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                              cwd=tmp_path)
    try:
        child = int(parent.stdout.readline())
        assert not _gone(child)
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 10
        while not _gone(child) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _gone(child), f"simulator process {child} outlived its killed parent"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(5)
        parent.stdout.close()

"""Cancellation reaches the simulator process (issue 14): a timed-out or halted job stops
the render in the child that hosts the scanner simulator, the laser goes off, and the
next job runs (sim/process.py)."""

from __future__ import annotations

import asyncio
import os
import time

import pytest

from sim.process import ProcessBench
from station.app import create_app
from tests.station.conftest import client_for, wait_result, write_recipes
from tests.station.test_cancel import BIG

_TICK = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` (all its threads), from /proc."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _TICK  # utime, stime (fields 14, 15)


async def _cpu_share(pid: int, window_s: float = 0.5) -> float:
    """The child's CPU use over ``window_s`` in cores (1.0 = one core busy)."""
    c0, t0 = _cpu_s(pid), time.monotonic()
    await asyncio.sleep(window_s)
    return (_cpu_s(pid) - c0) / (time.monotonic() - t0)


async def _busy(pid: int, timeout_s: float) -> bool:
    """True once the child uses most of a core (its render started)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if await _cpu_share(pid) > 0.5:
            return True
    return False


async def _quiet_within(pid: int, timeout_s: float) -> float:
    """Seconds until the child's CPU use drops under 5 % of a core (fails after timeout)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if await _cpu_share(pid, 0.3) < 0.05:
            return time.monotonic() - t0
    share = await _cpu_share(pid, 0.5)
    raise AssertionError(f"simulator process {pid} still uses {share:.2f} cores "
                         f"{timeout_s} s after the cancel")


@pytest.fixture
def settings(sim_settings, tmp_path):
    recipes = write_recipes(tmp_path / "recipes3", [BIG])
    small = sim_settings().recipes_dir  # cmd-small, psd-small

    def make(**kw):
        for f in small.glob("*.yaml"):
            (recipes / f.name).write_text(f.read_text())
        return sim_settings(recipes_dir=recipes,
                            simulator={"scene": "lens-small-ok",
                                       "devices": ["scanner", "psd"], "process": True},
                            **kw)

    return make


@pytest.mark.slow
async def test_timeout_and_halt_stop_the_render_in_the_simulator_process(settings):
    app = create_app(settings(jobs={"acquisition_timeout_s": 3.0}))
    async with client_for(app) as c:
        bench = app.state.station.bench
        assert isinstance(bench, ProcessBench)
        pid = bench.child_pid
        for recipe in ("cmd-big", "cmd-small"):
            r = await c.post(f"/api/v1/recipes/{recipe}/prepare", params={"wait": "true"})
            assert r.status_code == 200, r.text
        # A small job first: the child's render kernels are compiled (or loaded from the
        # cache) here, a step no render check can interrupt.
        r = await c.post("/api/v1/jobs", json={"part_id": "warm", "recipe_id": "cmd-small"})
        assert (await wait_result(c, r.json()["job_id"], 120))["result_state"] == "Completed"

        # 1. A timeout: the job fails with the timeout reason and the child goes quiet.
        r = await c.post("/api/v1/jobs", json={"part_id": "big", "recipe_id": "cmd-big"})
        assert r.status_code == 202, r.text
        assert await _busy(pid, 30), "the big render never started in the child"
        res = await wait_result(c, r.json()["job_id"], 60)
        assert res["result_state"] == "Failed", res
        assert "acquisition exceeded 3.0 s" in res["content"]["reason"]
        quiet_s = await _quiet_within(pid, 5)
        assert (await bench.device_state())["laser_on"] is False
        print(f"timeout: child quiet {quiet_s:.2f} s after the Failed result")
        assert (await c.get("/health")).status_code == 200

        # 2. The next small job runs on the same child.
        await c.post("/api/v1/system/reset")
        r = await c.post("/api/v1/jobs", json={"part_id": "small", "recipe_id": "cmd-small"})
        assert r.status_code == 202, r.text
        res = await wait_result(c, r.json()["job_id"], 60)
        assert res["result_state"] == "Completed", res
        assert bench.child_pid == pid

        # 3. A halt: the job is aborted and the child goes quiet; the station recovers.
        r = await c.post("/api/v1/jobs", json={"part_id": "big2", "recipe_id": "cmd-big"})
        assert r.status_code == 202, r.text
        assert await _busy(pid, 30)
        assert (await c.post("/api/v1/system/halt")).status_code == 200
        res = await wait_result(c, r.json()["job_id"], 30)
        assert res["result_state"] == "Aborted", res
        quiet_s = await _quiet_within(pid, 5)
        print(f"halt: child quiet {quiet_s:.2f} s after the Aborted result")
        assert (await bench.device_state())["laser_on"] is False
        assert (await c.post("/api/v1/system/reset")).status_code == 200
        r = await c.post("/api/v1/jobs", json={"part_id": "small2", "recipe_id": "cmd-small"})
        res = await wait_result(c, r.json()["job_id"], 60)
        assert res["result_state"] == "Completed", res

"""Work that is refused before it starts, and work that stops when it is told to (issue 14):
the per-job memory budget, timed-out / halted / stopped jobs ending their render threads,
and ``/ready`` answering "warming" while the start-up warms kernels in the background."""

from __future__ import annotations

import asyncio
import threading
import time

import httpx
import pytest

import station.runtime.rig as runtime
from pipeline import cancel
from sim import render as render_mod
from station.app import create_app
from station.inspection import budget
from station.inspection.recipes import Recipe
from station.store import Store
from tests.station.conftest import AUTH, LENS, client_for, serve, wait_result, write_recipes

#: 1024×1024 beams × 128 rays = the scene bound (2**27 rays): minutes of tracing on two
#: cores, a few seconds per block of 64 lines.
BIG = {"id": "cmd-big", "method": "cmd", "threshold": {"strategy": "mad"},
       "masks": {"edge_margin_mm": 1.0}, "tolerance": "1/2×0.25",
       "acquisition": {"spatial": [1024, 1024], "angular": [3, 3], "field_mm": [16, 16],
                       "rays_per_beam": 128}}
NO_ANGULAR = {"id": "cmd-auto", "method": "cmd", "threshold": {"strategy": "mad"},
              "masks": {"edge_margin_mm": 1.0}, "tolerance": "1/2×0.25",
              "acquisition": {"spatial": [48, 48], "field_mm": [16, 16]}}


@pytest.fixture
def settings(sim_settings, tmp_path):
    recipes = write_recipes(tmp_path / "recipes2", [BIG, NO_ANGULAR])

    def make(**kw):
        return sim_settings(recipes_dir=recipes, **kw)

    return make


@pytest.fixture
def render_watch(monkeypatch):
    """Events set when the scanner render starts and when its thread leaves it."""
    started, ended = threading.Event(), threading.Event()
    outcome: list[BaseException | None] = []
    original = render_mod._scanner_arrays

    def watched(*a, **kw):
        started.set()
        try:
            out = original(*a, **kw)
        except BaseException as exc:
            outcome.append(exc)
            raise
        else:
            outcome.append(None)
            return out
        finally:
            ended.set()

    monkeypatch.setattr(render_mod, "_scanner_arrays", watched)
    return started, ended, outcome


async def _wait(event: threading.Event, timeout_s: float) -> bool:
    return await asyncio.to_thread(event.wait, timeout_s)


def test_estimate_scales_with_the_acquisition_and_refuses_over_the_budget():
    small = Recipe.model_validate({**NO_ANGULAR, "acquisition": {"spatial": [48, 48],
                                                                  "angular": [5, 5]}})
    big = Recipe.model_validate({**NO_ANGULAR, "acquisition": {"spatial": [2000, 2000],
                                                                "angular": [9, 9]}})
    e_small = budget.estimate(small, simulated=True)
    e_big = budget.estimate(big, simulated=True)
    assert e_small.sizes["map_values"] == 48 * 48 * 25
    # 2000×2000×81 float32 = 1.3 GB per copy: far over a 2 GiB budget with the copies
    assert e_big.bytes >= 2000 * 2000 * 81 * 4 * 4
    assert budget.check(small, 2048, "a job", simulated=True) == e_small
    with pytest.raises(budget.BudgetExceededError, match=r"more than the per-job memory "
                       r"budget of 2048 MiB") as info:
        budget.check(big, 2048, "a job", simulated=True)
    assert info.value.status_code == 422 and info.value.code == "memory_budget_exceeded"
    assert "spatial [2000, 2000]" in str(info.value)


async def test_a_job_over_the_budget_is_refused_before_any_work(settings, render_watch):
    started, _, _ = render_watch
    app = create_app(settings(jobs={"memory_budget_mb": 100}))
    async with client_for(app) as c:
        r = await c.post("/api/v1/recipes/cmd-auto/prepare", params={"wait": "true"})
        assert r.status_code == 200, r.text
        # The recipe leaves the angular bins to the part's setup: 64×64 bins make its
        # deflection map 48×48×64×64 — about 230 MB with the working copies.
        wide = {**LENS, "name": "wide", "scanner": {"angular": [64, 64]}}
        assert (await c.put("/api/v1/sim/part", json={"scene": wide})).status_code == 200
        r = await c.post("/api/v1/jobs", json={"part_id": "p1", "recipe_id": "cmd-auto"})
        assert r.status_code == 422, r.text
        err = r.json()["error"]
        assert err["code"] == "memory_budget_exceeded"
        assert "angular [64, 64]" in err["message"] and "100 MiB" in err["message"]
        assert "memory_budget_mb" in err["hint"]
        assert (await c.get("/api/v1/results")).json()["items"] == []
        assert not started.is_set()
        # the same recipe on a part with the default 9×9 bins fits and runs
        assert (await c.put("/api/v1/sim/part", json={"scene": "lens-small-ok"})
                ).status_code == 200
        r = await c.post("/api/v1/jobs", json={"part_id": "p2", "recipe_id": "cmd-auto"})
        assert r.status_code == 202, r.text
        assert (await wait_result(c, r.json()["job_id"], 120))["result_state"] == "Completed"
    app = create_app(settings(jobs={"memory_budget_mb": 1}))
    async with client_for(app) as c:
        r = await c.post("/api/v1/recipes/cmd-auto/prepare")
        assert r.status_code == 422 and "teaching" in r.json()["error"]["message"], r.text


@pytest.mark.slow
async def test_a_timed_out_acquisition_stops_its_render(settings, render_watch):
    started, ended, outcome = render_watch
    app = create_app(settings(jobs={"acquisition_timeout_s": 1.0}))
    async with client_for(app) as c:
        assert (await c.post("/api/v1/recipes/cmd-big/prepare",
                             params={"wait": "true"})).status_code == 200
        r = await c.post("/api/v1/jobs", json={"part_id": "big", "recipe_id": "cmd-big"})
        assert r.status_code == 202, r.text
        assert await _wait(started, 60)
        res = await wait_result(c, r.json()["job_id"], 60)
        assert res["result_state"] == "Failed"
        assert "acquisition exceeded 1.0 s" in res["content"]["reason"]
        # the render thread ends at its next block, not minutes later
        assert await _wait(ended, 30)
        assert isinstance(outcome[0], cancel.Cancelled)
        assert (await c.get("/health")).status_code == 200
        assert app.state.station.bench.scanner_sim.laser_on is False


@pytest.mark.slow
async def test_halt_and_stop_end_the_work_fast_with_the_laser_off(settings, render_watch):
    started, ended, outcome = render_watch
    app = create_app(settings())
    async with client_for(app) as c:
        assert (await c.post("/api/v1/recipes/cmd-big/prepare",
                             params={"wait": "true"})).status_code == 200
        r = await c.post("/api/v1/jobs", json={"part_id": "big", "recipe_id": "cmd-big"})
        assert await _wait(started, 60)
        assert (await c.post("/api/v1/system/halt")).status_code == 200
        res = await wait_result(c, r.json()["job_id"], 60)
        assert res["result_state"] == "Aborted", res
        assert await _wait(ended, 30)
        assert isinstance(outcome[0], cancel.Cancelled)
        assert (await c.post("/api/v1/system/reset")).status_code == 200
        started.clear(), ended.clear(), outcome.clear()
        r = await c.post("/api/v1/jobs", json={"part_id": "big2", "recipe_id": "cmd-big"})
        assert r.status_code == 202, r.text
        assert await _wait(started, 60)
        t0 = time.monotonic()
    # leaving the client stops the station mid-render (what SIGINT/SIGTERM do)
    assert time.monotonic() - t0 < 10
    assert await _wait(ended, 10)
    assert app.state.station.bench.scanner_sim.laser_on is False
    store = Store(app.state.settings.var_dir)
    store.open()
    try:
        res = store.get_result(r.json()["job_id"])
    finally:
        store.close()
    assert res["result_state"] == "Aborted"
    assert res["content"]["reason"] == "station stopped while the job was in flight"


async def test_ready_answers_warming_while_the_kernels_warm_up(sim_settings, monkeypatch):
    release = threading.Event()
    monkeypatch.setattr(runtime, "_warm_kernels", lambda: release.wait(60))
    app = create_app(sim_settings(warm_kernels=True))
    t0 = time.monotonic()
    server, task, url = await serve(app)
    try:
        async with httpx.AsyncClient(base_url=url, headers=AUTH, timeout=10) as c:
            r = await c.get("/ready")
            opened_s = time.monotonic() - t0
            assert r.status_code == 503 and r.json()["warming"] is True, r.text
            assert opened_s < 2.0, opened_s  # the warm-up would hold it for 60 s
            assert (await c.get("/health")).status_code == 200
            release.set()
            async with asyncio.timeout(30):
                while (r := await c.get("/ready")).status_code != 200:
                    assert r.json()["warming"] is True
                    await asyncio.sleep(0.05)
            assert r.json() == {"ready": True, "reason": "ready", "state": "Initialized"}
    finally:
        release.set()
        server.should_exit = True
        await asyncio.wait_for(task, 30)

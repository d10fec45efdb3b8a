"""Sim tier: whole inspection cycles through the REST API against the device simulators.

The station runs in simulator mode: the bench serves the scanner (TCP) and the
PSD (Modbus TCP) on 127.0.0.1 and the real drivers talk to them. Parts are a
12 mm biconvex lens (48×48 scan, 5×5 bins) with seeded manufacturing
variation; the recipes teach per-pixel k·σ thresholds on four good parts.
"""

from __future__ import annotations

import math

import pytest

from station.app import create_app
from tests.station.conftest import ABSORBER, BUBBLE, client_for, wait_result


async def place(c, scene):
    r = await c.put("/api/v1/sim/part", json={"scene": scene})
    assert r.status_code == 200, r.text
    return r.json()


async def inspect(c, recipe, scene, part_id):
    await place(c, scene)
    r = await c.post("/api/v1/jobs", json={"part_id": part_id, "recipe_id": recipe})
    assert r.status_code == 202, r.text
    return await wait_result(c, r.json()["job_id"])


def near(defects, xy, tol_mm=0.5):
    return [d for d in defects if math.dist(d["center_mm"], xy) <= tol_mm]


@pytest.mark.parametrize("recipe", ["cmd-small", "psd-small"])
async def test_whole_cycle_ok_and_nok_parts(sim_settings, recipe):
    app = create_app(sim_settings())
    async with client_for(app) as c:
        system = (await c.get("/api/v1/system")).json()
        assert system["mode"] == "simulator" and system["state"] == "Initialized"
        assert sorted(system["devices"]) == ["psd", "scanner"]
        r = await c.post(f"/api/v1/recipes/{recipe}/prepare", params={"wait": "true"})
        assert r.status_code == 200 and r.json()["is_prepared"], r.text
        events = (await c.get("/api/v1/events/recent")).json()["items"]
        progress = [e["data"] for e in events if e["type"] == "RecipePrepareProgress"]
        assert progress[-1] == {"recipe_id": recipe, "done": 4, "total": 4,
                                "text": "statistics done"}

        ok = await inspect(c, recipe, "lens-small-ok#7", "good-1")
        assert ok["result_state"] == "Completed"
        assert ok["content"]["verdict"] == "OK", ok["content"]
        assert ok["content"]["defects"] == []

        for scene, name in ((BUBBLE, "bubble"), (ABSORBER, "absorber")):
            res = await inspect(c, recipe, scene, name)
            content = res["content"]
            assert content["verdict"] == "NOK", (name, content)
            assert "above 0.25 mm" in content["reason"] or "exceed" in content["reason"]
            truth = scene["defects"][0]["center_mm"][:2]
            assert near(content["defects"], truth), (name, truth, content["defects"])
            assert content["recipe"] == {"id": recipe, "version": 1,
                                         "method": recipe.split("-")[0]}
            png = await c.get(f"/api/v1/results/{res['job_id']}/artifacts/score.png")
            assert png.status_code == 200 and png.headers["content-type"] == "image/png"


async def test_device_fault_mid_scan_then_reset(sim_settings):
    app = create_app(sim_settings())
    async with client_for(app) as c:
        station = app.state.station
        assert (await c.post("/api/v1/recipes/cmd-small/prepare",
                             params={"wait": "true"})).status_code == 200
        await place(c, "lens-small-ok#7")
        # The scanner reports a laser fault (an ERROR frame) half-way through the scan.
        station.bench.inject_fault("scanner", "error", line=20)
        r = await c.post("/api/v1/jobs", json={"part_id": "p-fault", "recipe_id": "cmd-small"})
        res = await wait_result(c, r.json()["job_id"])
        assert res["result_state"] == "Failed"
        assert "acquisition failed" in res["content"]["reason"]
        assert "scanner" in res["content"]["reason"]
        system = (await c.get("/api/v1/system")).json()
        assert system["state"] == "Error"
        assert [cd["device"] for cd in system["conditions"]] == ["scanner"]
        assert station.bench.scanner_sim.laser_on is False  # the driver stopped the laser
        r = await c.post("/api/v1/system/reset")
        assert r.status_code == 200 and r.json()["state"] == "Ready"
        res = await inspect(c, "cmd-small", "lens-small-ok#7", "p-after")
        assert res["content"]["verdict"] == "OK"


@pytest.mark.parametrize(
    ("scene", "text"),
    [
        ("no-such-scene", "no scene named 'no-such-scene'"),
        ({"object": {"kind": "lens", "diameter_mm": -3}}, "diameter_mm"),
        ({"object": {"kind": "teapot"}}, "invalid scene"),
        ({"defects": [{"kind": "bubble", "radius_mm": 0.1, "colour": "red"}]}, "unknown key"),
        ("lens-small-ok#x", "part number"),
    ],
)
async def test_invalid_scene_is_422_and_keeps_the_part(sim_settings, scene, text):
    app = create_app(sim_settings())
    async with client_for(app) as c:
        before = (await c.get("/api/v1/sim/part")).json()
        r = await c.put("/api/v1/sim/part", json={"scene": scene})
        assert r.status_code == 422, r.text
        assert text in r.json()["error"]["message"]
        after = (await c.get("/api/v1/sim/part")).json()
        assert after["name"] == before["name"] == "lens-small-ok"
        assert after["hash"] == before["hash"]


async def test_inline_scene_and_truth(sim_settings):
    app = create_app(sim_settings())
    async with client_for(app) as c:
        info = await place(c, BUBBLE)
        assert info["name"] == "lens-small-bubble"
        assert info["defects"] == [{"name": "bubble-0", "kind": "bubble",
                                    "center_mm": [1.5, -1.0]}]

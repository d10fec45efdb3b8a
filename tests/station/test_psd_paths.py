"""The PSD method's two read paths through the REST API: the scanner's LINE stream and
Modbus. Faults on either path fail the job with a clear error and leave the laser off."""

from __future__ import annotations

import pytest

from station.app import create_app
from tests.station.conftest import client_for, sim_recipe, wait_result, write_recipes


@pytest.fixture
def psd_settings(sim_settings, tmp_path):
    recipes = tmp_path / "psd-recipes"
    stream, modbus = sim_recipe("psd-stream", "psd", 0.02), sim_recipe("psd-modbus", "psd", 0.02)
    for r in (stream, modbus):
        r.pop("teach", None)
        r["threshold"] = {"strategy": "fixed", "value": 1.0}
    stream["acquisition"] = {**stream["acquisition"], "psd_source": "stream"}
    modbus["acquisition"] = {**modbus["acquisition"], "psd_source": "modbus"}
    write_recipes(recipes, [stream, modbus])
    return lambda: sim_settings(recipes_dir=recipes)


async def job(c, recipe, part="p"):
    r = await c.post(f"/api/v1/recipes/{recipe}/prepare", params={"wait": "true"})
    assert r.status_code == 200, r.text
    r = await c.post("/api/v1/jobs", json={"part_id": part, "recipe_id": recipe})
    assert r.status_code == 202, r.text
    return await wait_result(c, r.json()["job_id"])


@pytest.mark.parametrize("recipe", ["psd-stream", "psd-modbus"])
async def test_both_paths_complete(psd_settings, recipe):
    app = create_app(psd_settings())
    async with client_for(app) as c:
        res = await job(c, recipe)
        assert res["result_state"] == "Completed", res
        scan = app.state.station.bench.scanner_sim.scans[-1]
        assert scan.config.counts is False  # the PSD method reads no counts on either path
        assert scan.config.psd_stream is (recipe == "psd-stream")


@pytest.mark.parametrize(("recipe", "device", "kind", "kw", "text"), [
    ("psd-stream", "scanner", "psd_nan", {"line": 10}, "PSD mean at point"),
    ("psd-modbus", "psd", "exception", {"after": 40, "code": 4}, "Modbus exception 4"),
])
async def test_fault_on_either_path_fails_the_job_with_the_laser_off(
        psd_settings, recipe, device, kind, kw, text):
    app = create_app(psd_settings())
    async with client_for(app) as c:
        bench = app.state.station.bench
        bench.scanner_sim.faults.add("stall", line=20, seconds=2.0)  # laser on while it fails
        bench.inject_fault(device, kind, **kw)
        res = await job(c, recipe, "p-fault")
        assert res["result_state"] == "Failed", res
        assert "acquisition failed" in res["content"]["reason"] and text in res["content"][
            "reason"], res["content"]
        assert bench.scanner_sim.laser_on is False
        assert bench.scanner_sim.laser_events[-1][1] == "STOP"  # stopped by the driver
        assert (await c.get("/api/v1/system")).json()["state"] == "Error"


async def test_psd_source_is_validated(psd_settings, tmp_path):
    from station.inspection.methods.scanner import ScanParams

    with pytest.raises(ValueError, match="psd_source"):
        ScanParams.from_recipe({"psd_source": "udp"})

"""Sim tier (issue 29, parts 1 and 3), through REST and ``station inspect``, on a lens type
no shipped file holds (25 mm, its own radii and glass, placement scatter in its lot):

* a recipe stating ``threshold.false_reject_rate`` is refused at prepare when its lot is
  too small, with the lot size it needs; with that lot it prepares and reports the
  expected false rejects per 1000 parts, and every result carries the rate;
* the laser at 70 % of its taught power: NOK "acquisition degraded: …", a condition
  (REST, the PLC's FAULT), counted apart from defect rejects; after a reset, as taught.
"""

from __future__ import annotations

import json

import yaml

from station.app import create_app
from station.cli import main as station_main
from station.settings import load_settings
from tests.station.conftest import ADMIN, client_for, wait_result, write_recipes

LENS25 = {
    "name": "lens25-ok",
    "object": {"kind": "lens", "diameter_mm": 25.0, "center_thickness_mm": 4.2,
               "front_radius_mm": 41.0, "back_radius_mm": -87.0, "ior": 1.62},
    "variation": {"shift_sigma_mm": 0.15, "radius_rel_sigma": 0.002},
}
ACQ = {"spatial": [40, 40], "angular": [3, 3], "field_mm": [30, 30], "timeout_s": 60}


def _recipe(rid: str, n: int) -> dict:
    return {"id": rid, "method": "cmd", "acquisition": ACQ,
            "threshold": {"false_reject_rate": 0.01, "max_k": 9.0},
            "masks": {"edge_margin_mm": 1.5}, "tolerance": "1/2×0.5",
            "quality": {"max_noise": 1.5},  # the noise gate is opt-in (station.inspection.quality)
            "teach": {"parts": [f"lens25-ok#{k}" for k in range(1, n + 1)]}}


def _settings(tmp_path):
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    (scenes / "lens25-ok.yaml").write_text(yaml.safe_dump(LENS25))
    recipes = write_recipes(tmp_path / "recipes", [_recipe("rate-few", 4),
                                                   _recipe("rate-lens", 12)])
    return scenes, recipes, load_settings(
        tmp_path / "none.yaml", mode="simulator", var_dir=tmp_path / "var",
        recipes_dir=recipes, scenes_dir=scenes, warm_kernels=False, admin_token=ADMIN,
        simulator={"scene": "lens25-ok", "devices": ["scanner"]})


async def _inspect(c, recipe, scene, part_id):
    assert (await c.put("/api/v1/sim/part", json={"scene": scene})).status_code == 200
    r = await c.post("/api/v1/jobs", json={"part_id": part_id, "recipe_id": recipe})
    assert r.status_code == 202, r.text
    return await wait_result(c, r.json()["job_id"], timeout_s=120)


async def test_stated_rate_and_degraded_acquisition_through_rest(tmp_path):
    _, _, settings = _settings(tmp_path)
    app = create_app(settings)
    async with client_for(app) as c:
        # Too small a lot: refused at prepare, naming the lot size the rate needs.
        await c.post("/api/v1/recipes/rate-few/prepare", params={"wait": "true"})
        few = (await c.get("/api/v1/recipes/rate-few")).json()
        assert few["is_prepared"] is False
        error = few["prepare"]["error"]
        assert "cannot meet false_reject_rate 0.01" in error and "needs" in error
        need = int(error.rsplit("needs ", 1)[1].split()[0])
        assert 4 < need <= 12
        assert (await c.get("/api/v1/system")).json()["state"] != "Error"  # not a device

        r = await c.post("/api/v1/recipes/rate-lens/prepare", params={"wait": "true"})
        assert r.status_code == 200, r.text
        body = (await c.get("/api/v1/recipes/rate-lens")).json()
        assert body["is_prepared"], body["prepare"]
        assert body["expected_false_reject_rate"] <= 0.01
        assert body["min_teach_parts"] == need
        report = body["false_reject"]
        assert report["n_parts"] == 12 and report["multiplier"] <= 9.0
        assert report["expected_false_rejects_per_1000"] <= 10.0

        good = await _inspect(c, "rate-lens", "lens25-ok#31", "good-1")
        content = good["content"]
        assert content["verdict"] == "OK", content["reason"]
        assert content["expected_false_reject_rate"] == body["expected_false_reject_rate"]
        assert content["acquisition_quality"]["degraded"] is False
        assert 0.95 < content["acquisition_quality"]["beam_power_ratio"] < 1.05

        # An ageing laser: 70 % of the taught power.
        app.state.station.bench.set_scanner_noise(laser_power=0.7)
        low = await _inspect(c, "rate-lens", "lens25-ok#32", "good-2")
        content = low["content"]
        assert low["result_state"] == "Completed" and content["verdict"] == "NOK"
        assert content["reason"].startswith("acquisition degraded: laser power ")
        assert 0.6 < content["acquisition_quality"]["beam_power_ratio"] < 0.78
        assert content["defects"] == [] and content["acquisition_quality"]["degraded"]
        system = (await c.get("/api/v1/system")).json()
        assert system["state"] == "Error"
        assert [cd["code"] for cd in system["conditions"]] == ["acquisition_degraded"]
        metrics = (await c.get("/metrics")).text
        assert 'station_rejects_total{cause="acquisition_degraded"} 1' in metrics
        assert 'cause="defects"' not in metrics

        app.state.station.bench.set_scanner_noise(laser_power=1.0)  # the laser replaced
        r = await c.post("/api/v1/system/reset", headers={"Authorization": f"Bearer {ADMIN}"})
        assert r.status_code == 200 and r.json()["state"] == "Ready", r.text
        again = await _inspect(c, "rate-lens", "lens25-ok#33", "good-3")
        assert again["content"]["verdict"] == "OK", again["content"]["reason"]

        # A degrading detector: 16× fewer photons, 4× the noise. A good part and one with
        # an absorber are both NOK "acquisition degraded: noise …" — neither is OK.
        app.state.station.bench.set_scanner_noise(full_well_e=20_000 / 16)
        absorber = {**LENS25, "name": "lens25-absorber", "defects": [
            {"kind": "absorber", "center_mm": [3.0, -2.0, 0.0], "radius_mm": 0.5}]}
        for scene in ("lens25-ok#34", absorber):
            noisy = await _inspect(c, "rate-lens", scene, "noisy")
            content = noisy["content"]
            assert content["verdict"] == "NOK" and content["defects"] == []
            assert content["reason"].startswith("acquisition degraded: noise "), content
            assert content["acquisition_quality"]["noise_level"] > 2.5
            r = await c.post("/api/v1/system/reset",
                             headers={"Authorization": f"Bearer {ADMIN}"})
            assert r.status_code == 200, r.text
        metrics = (await c.get("/metrics")).text
        assert 'station_rejects_total{cause="acquisition_degraded"} 3' in metrics


def test_station_inspect_reports_the_teach_lot_and_refuses_a_small_one(tmp_path, capsys):
    scenes, recipes, _ = _settings(tmp_path)
    args = ["inspect", "lens25-ok#40", "--method", "cmd", "--recipes-dir", str(recipes),
            "--scenes-dir", str(scenes)]
    assert station_main([*args, "--recipe", "rate-few"]) != 0
    assert "needs" in capsys.readouterr().err
    assert station_main([*args, "--recipe", "rate-lens", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["verdict"] == "OK", out["reason"]
    assert out["teach"]["n_parts"] == 12
    assert out["expected_false_reject_rate"] == out["teach"]["expected_false_reject_rate"]
    assert out["expected_false_reject_rate"] <= 0.01

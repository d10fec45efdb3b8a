"""inverse-lf through the daemon: prepare (teach, stored as .npz), jobs, verdicts with reasons."""

from __future__ import annotations

import math

import yaml

from station.app import create_app
from station.settings import REPO_ROOT, load_settings
from tests.station.conftest import ADMIN, client_for, wait_result

CAMERA = {"shape": [64, 64], "pixel_mm": 0.4, "acceptance_deg": 1.0, "samples_per_pixel": 16}


def _settings(tmp_path):
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    for name in ("lens-biconvex-ok", "lens-biconvex-bubble", "vial-ok", "vial-shift2mm"):
        data = yaml.safe_load((REPO_ROOT / "config" / "scenes" / f"{name}.yaml").read_text())
        data["camera"] = CAMERA  # small renders
        (scenes / f"{name}.yaml").write_text(yaml.safe_dump(data))
    recipes = tmp_path / "recipes"
    recipes.mkdir()
    for rid, ref in (("lens-ilf", "lens-biconvex-ok"), ("vial-ilf", "vial-ok")):
        (recipes / f"{rid}.yaml").write_text(yaml.safe_dump({
            "id": rid, "method": "inverse-lf",
            "acquisition": {"exposure_us": 8000.0, "pixel_mm": 0.4},
            "masks": {"edge_margin_mm": 0.4}, "tolerance": "1/2×0.25", "min_area_px": 1,
            "teach": {"reference": ref}}))
    return load_settings(
        tmp_path / "none.yaml", mode="simulator", var_dir=tmp_path / "var",
        recipes_dir=recipes, scenes_dir=scenes, warm_kernels=False, admin_token=ADMIN,
        simulator={"scene": "lens-biconvex-ok", "devices": ["camera", "lfg"]})


async def _job(c, recipe, scene, part_id):
    r = await c.put("/api/v1/sim/part", json={"scene": scene})
    assert r.status_code == 200, r.text
    r = await c.post("/api/v1/jobs", json={"part_id": part_id, "recipe_id": recipe})
    assert r.status_code == 202, r.text
    return await wait_result(c, r.json()["job_id"])


async def test_inverse_lf_recipe_through_the_api(tmp_path):
    app = create_app(_settings(tmp_path))
    async with client_for(app) as c:
        for rid in ("lens-ilf", "vial-ilf"):
            r = await c.post(f"/api/v1/recipes/{rid}/prepare", params={"wait": "true"})
            assert r.status_code == 200 and r.json()["is_prepared"], r.text
        ok = await _job(c, "lens-ilf", "lens-biconvex-ok", "lens-1")
        assert ok["content"]["verdict"] == "OK", ok["content"]
        bad = await _job(c, "lens-ilf", "lens-biconvex-bubble", "lens-2")
        content = bad["content"]
        assert content["verdict"] == "NOK" and "misaligned" not in (content["reason"] or "")
        assert any(math.dist(d["center_mm"], (0.0, 0.0)) < 0.6 for d in content["defects"])
        good_vial = await _job(c, "vial-ilf", "vial-ok", "vial-1")
        assert good_vial["content"]["verdict"] == "OK", good_vial["content"]
        shifted = await _job(c, "vial-ilf", "vial-shift2mm", "vial-2")
        assert shifted["content"]["verdict"] == "NOK"
        assert shifted["content"]["reason"].startswith("misaligned or wrong part type")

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
        if name.startswith("lens"):  # the same part placed 2 mm off (feeder scatter)
            data["name"] = f"{name}-shift2"
            data["pose"] = {"shift_mm": [2.0, 0.0, 0.0]}
            (scenes / f"{name}-shift2.yaml").write_text(yaml.safe_dump(data))
    recipes = tmp_path / "recipes"
    recipes.mkdir()
    for rid, ref, capture in (("lens-ilf", "lens-biconvex-ok", 5.0),
                              ("vial-ilf", "vial-ok", 5.0),
                              ("vial-ilf-tight", "vial-ok", 1.0)):
        (recipes / f"{rid}.yaml").write_text(yaml.safe_dump({
            "id": rid, "method": "inverse-lf",
            "acquisition": {"exposure_us": 8000.0, "pixel_mm": 0.4},
            "masks": {"edge_margin_mm": 0.4}, "tolerance": "1/2×0.25", "min_area_px": 1,
            "teach": {"reference": ref}, "registration": {"capture_mm": capture}}))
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
        # Registered (station.inspection.methods.camera): the vial 2 mm off is found there and the
        # light field moved with it.
        shifted = await _job(c, "vial-ilf", "vial-shift2mm", "vial-2")
        assert shifted["content"]["verdict"] == "OK", shifted["content"]
        assert abs(shifted["content"]["pose"]["shift_mm"][0] - 2.0) < 0.2


async def test_inverse_lf_registers_a_part_placed_off_the_taught_pose(tmp_path):
    """A lens 2 mm off the taught place (before registration: 100 % false rejects from
    1 mm): the good part stays OK, the bubble is found where it lies, the pose is
    reported; beyond the recipe's capture range the part is NOK "misplaced", without a
    list of defects."""
    app = create_app(_settings(tmp_path))
    async with client_for(app) as c:
        for rid in ("lens-ilf", "vial-ilf-tight"):
            r = await c.post(f"/api/v1/recipes/{rid}/prepare", params={"wait": "true"})
            assert r.status_code == 200 and r.json()["is_prepared"], r.text
        ok = (await _job(c, "lens-ilf", "lens-biconvex-ok-shift2", "lens-3"))["content"]
        assert ok["verdict"] == "OK", ok
        assert abs(ok["pose"]["shift_mm"][0] - 2.0) < 0.2 and abs(ok["pose"]["shift_mm"][1]) < 0.2
        assert ok["pose"]["rotation_deg"] == 0.0
        bad = (await _job(c, "lens-ilf", "lens-biconvex-bubble-shift2", "lens-4"))["content"]
        assert bad["verdict"] == "NOK" and not bad["reason"].startswith(("misaligned", "misplaced"))
        assert any(math.dist(d["center_mm"], (2.0, 0.0)) < 0.6 for d in bad["defects"]), bad
        assert abs(bad["pose"]["shift_mm"][0] - 2.0) < 0.2
        far = (await _job(c, "vial-ilf-tight", "vial-shift2mm", "vial-3"))["content"]
        assert far["verdict"] == "NOK" and far["reason"].startswith("misplaced"), far
        assert "capture range 1 mm" in far["reason"] and far["defects"] == []
        assert abs(far["pose"]["shift_mm"][0] - 2.0) < 0.2
        near = (await _job(c, "vial-ilf-tight", "vial-ok", "vial-4"))["content"]
        assert near["verdict"] == "OK" and max(map(abs, near["pose"]["shift_mm"])) < 0.1

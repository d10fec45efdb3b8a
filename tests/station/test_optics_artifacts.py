"""The lens's power map as a result artifact (issue 24), through the simulator and REST.

Sim tier: the 12 mm test lens (48×48 PSD scan) with a recipe measuring optics; the
result's ``power.png`` is a real PNG served by the artifact route and ``power.npz`` holds
the local power — near the fitted power on the part, as a lens's −½∇·w must be.
"""

from __future__ import annotations

import io

import cv2
import numpy as np
import yaml

from pipeline.optics import thick_lens_efl
from station.app import create_app
from station.store import artifacts
from tests.station.conftest import BUBBLE, LENS, client_for, sim_recipe, wait_result


async def _inspect(c, recipe: str, scene, part_id: str) -> dict:
    assert (await c.put("/api/v1/sim/part", json={"scene": scene})).status_code == 200
    r = await c.post("/api/v1/jobs", json={"part_id": part_id, "recipe_id": recipe})
    assert r.status_code == 202, r.text
    return await wait_result(c, r.json()["job_id"])


async def test_power_map_artifact_of_a_lens_scan(sim_settings):
    settings = sim_settings()
    (settings.recipes_dir / "psd-optics.yaml").write_text(yaml.safe_dump(
        {**sim_recipe("psd-optics", "psd", 0.02), "optics": {"enabled": True}}))
    async with client_for(create_app(settings)) as c:
        r = await c.post("/api/v1/recipes/psd-optics/prepare", params={"wait": "true"})
        assert r.status_code == 200, r.text
        res = await _inspect(c, "psd-optics", BUBBLE, "lens-1")
        content = res["content"]
        assert content["optics"] and content["artifacts"]["power.png"] > 0
        png = await c.get(f"/api/v1/results/{res['job_id']}/artifacts/power.png")
        assert png.status_code == 200 and png.headers["content-type"] == "image/png"
        assert png.content[:8] == b"\x89PNG\r\n\x1a\n"
        img = cv2.imdecode(np.frombuffer(png.content, np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and img.shape[1] > img.shape[0] >= 256  # two panels
        raw = await c.get(f"/api/v1/results/{res['job_id']}/artifacts/power.npz")
        assert raw.status_code == 200
        with np.load(io.BytesIO(raw.content)) as z:
            power, residual, mask = z["power_dpt"], z["residual_mrad"], z["mask"]
            xx, yy = np.meshgrid(z["x_mm"], z["y_mm"])
        assert power.shape == residual.shape == mask.shape == (48, 48) and mask.any()
        o = LENS["object"]
        nominal = 1000.0 / thick_lens_efl(o["front_radius_mm"], o["back_radius_mm"],
                                          o["center_thickness_mm"], o["ior"])
        assert abs(content["optics"]["power_dpt"] / nominal - 1) < 0.02
        # Near the axis the local power is the fitted (paraxial) one; towards the rim it
        # grows — the spherical aberration of a biconvex lens — by a few per cent here.
        cx, cy = content["optics"]["centre_mm"]
        r = np.hypot(xx - cx, yy - cy)
        p_axis = float(np.median(power[mask & (r < 2.0)]))
        p_rim = float(np.median(power[mask & (r > 4.0)]))
        assert abs(p_axis / content["optics"]["power_dpt"] - 1) < 0.02, p_axis
        assert p_rim > p_axis
        assert np.isfinite(residual[mask]).all()

        # A recipe without lens metrology has no power map (and no broken link to one).
        r = await c.post("/api/v1/recipes/psd-small/prepare", params={"wait": "true"})
        assert r.status_code == 200, r.text
        res = await _inspect(c, "psd-small", BUBBLE, "lens-2")
        assert "power.png" not in res["content"]["artifacts"]
        gone = await c.get(f"/api/v1/results/{res['job_id']}/artifacts/power.png")
        assert gone.status_code == 404


def test_power_image_scales_around_the_mean_power():
    power = np.full((20, 30), 25.0, np.float32)
    power[5, 5] = 30.0  # +20 %: the top of the ±10 % scale
    residual = np.zeros_like(power)
    mask = np.ones(power.shape, bool)
    mask[0] = False
    img = artifacts.power_image(power, residual, mask, 25.0, min_side=20)
    left = img[22:, :30]  # below the label band, the power panel (scale 1)
    assert tuple(left[10, 10]) == (247, 247, 247)  # P̄: white
    assert tuple(left[19 - 5, 5]) == (43, 24, 178)  # y up; BGR of the red end
    assert tuple(left[19, 12]) == (60, 60, 60)  # row 0 (not judged) at the bottom, grey

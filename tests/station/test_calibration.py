"""LFG calibration as a station action: REST route, progress events, stored record."""

from __future__ import annotations

import numpy as np
import yaml

import sim
from station.app import create_app
from station.inspection.methods.camera import CALIBRATION_SCENE
from tests.station.conftest import ADMIN, client_for, mock_station


def _settings(tmp_path):
    from station.settings import load_settings

    scenes = tmp_path / "scenes"
    scenes.mkdir()
    (scenes / "empty.yaml").write_text(yaml.safe_dump({**CALIBRATION_SCENE, "name": "empty"}))
    recipes = tmp_path / "recipes"
    recipes.mkdir()
    return load_settings(
        tmp_path / "none.yaml", mode="simulator", var_dir=tmp_path / "var",
        recipes_dir=recipes, scenes_dir=scenes, warm_kernels=False, admin_token=ADMIN,
        simulator={"scene": "empty", "devices": ["camera", "lfg"]})


async def test_calibration_through_the_api_recovers_the_central_pixels(tmp_path):
    app = create_app(_settings(tmp_path))
    async with client_for(app) as c:
        r = await c.get("/api/v1/calibration/lfg")
        assert r.status_code == 200 and r.json()["calibration"] is None
        assert (await c.get("/api/v1/calibration/lfg/data")).status_code == 404
        assert (await c.get("/api/v1/calibration/lfg/pixel",
                            params={"x_mm": 0, "y_mm": 0})).status_code == 404
        r = await c.post("/api/v1/calibration/lfg", params={"wait": "true"},
                         json={"exposure_us": 8000.0})
        assert r.status_code == 200, r.text
        summary = r.json()["calibration"]
        assert summary["lens_grid"] == [60, 60]
        assert summary["images"] == 1 + 2 * (10 + 10)
        assert abs(summary["lens_rotation_deg"]) < 0.1
        events = (await c.get("/api/v1/events/recent")).json()["items"]
        progress = [e["data"] for e in events if e["type"] == "LfgCalibrationProgress"]
        assert progress[-1]["done"] == progress[-1]["total"] == summary["images"]
        assert any(e["type"] == "LfgCalibrated" for e in events)
        record = (await c.get("/api/v1/calibration/lfg/data")).json()
        # f_LF for a ray from the camera's centre: the centre lens's central pixel, and
        # two display pixels further for a beam tilted by -atan(2 · 0.065 / 3).
        ray = (await c.get("/api/v1/calibration/lfg/pixel",
                           params={"x_mm": 0.0, "y_mm": 0.0})).json()
        tilt = float(np.degrees(np.arctan(-2 * 0.065 / 3.0)))
        tilted = (await c.get("/api/v1/calibration/lfg/pixel",
                              params={"x_mm": 0.0, "y_mm": 0.0, "theta_deg": tilt})).json()
        assert ray["ok"] and tilted["ok"]
        assert tilted["pixel"] == [ray["pixel"][0], ray["pixel"][1] + 2]
    # Stored with the station's data: a restart sees it.
    app2 = create_app(_settings_again(tmp_path))
    async with client_for(app2) as c:
        again = (await c.get("/api/v1/calibration/lfg")).json()["calibration"]
        assert again == summary
    truth_render = sim.render_camera(CALIBRATION_SCENE, "lfg")
    em = truth_render.emitter
    central = np.asarray(record["central_pixels"])
    idx = em["lens_index"]
    half = truth_render.x_mm.max()
    seen = np.all(np.abs(em["lens_centers_mm"]) < half - 0.4, axis=1)
    got = central[idx[:, 0], idx[:, 1]]
    match = np.all(got == em["central_pixels"], axis=1)
    # Within 0.15 display pixel of a pixel border (a tenth of the focal spot of the
    # camera's ±1° acceptance) both pixels are equally central (Fig. 3.4).
    pos = em["lens_centers_px"]
    border = np.min(np.minimum(pos - np.floor(pos), np.ceil(pos) - pos), axis=1)
    clear = seen & (border >= 0.15)
    assert clear.sum() > 60 and match[clear].mean() >= 0.99
    assert match[seen].mean() >= 0.95
    # Lenses the camera never saw are unusable, not guessed.
    usable = np.asarray(record["usable"], bool)
    outside = np.abs(em["lens_centers_mm"]).max(axis=1) > half + 1.0
    assert outside.sum() > 1000
    assert not usable[idx[outside, 0], idx[outside, 1]].any()


def _settings_again(tmp_path):
    from station.settings import load_settings

    return load_settings(
        tmp_path / "none.yaml", mode="simulator", var_dir=tmp_path / "var",
        recipes_dir=tmp_path / "recipes", scenes_dir=tmp_path / "scenes", warm_kernels=False,
        admin_token=ADMIN, simulator={"scene": "empty", "devices": ["camera", "lfg"]})


async def test_calibration_needs_the_devices(mock_settings):
    async with mock_station(mock_settings()) as c:
        r = await c.post("/api/v1/calibration/lfg")
        assert r.status_code == 404
        assert "camera and an lfg" in r.text


async def test_calibration_running_at_shutdown_ends_with_the_station(tmp_path):
    app = create_app(_settings(tmp_path))
    async with client_for(app) as c:
        r = await c.post("/api/v1/calibration/lfg", json={"exposure_us": 8000.0})
        assert r.status_code == 202, r.text
        assert r.json()["progress"]["state"] == "running"
        again = await c.post("/api/v1/calibration/lfg")
        assert again.status_code == 409
    # Leaving the lifespan stopped the station; the task-leak fixture checks the rest.
    task = app.state.station.calibration.task
    assert task.done()

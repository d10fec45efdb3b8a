"""darkfield / fusion-noise / fusion-snr through the light-controller and camera drivers.

Everything runs against the simulators on their wires (the light controller over TCP on
127.0.0.1, the simulated camera behind the Camera protocol), with the shipped recipes and
the ripple-lens scenes of ``config/scenes/fusion-*.yaml`` (56 x 56 px renders).
"""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

from drivers.base import DeviceSet
from drivers.errors import ConnectionLostError, DeviceFaultError
from sim.bench import SimBench
from station.cli import inspect_scene
from station.inspection.methods import MethodContext
from station.inspection.methods.fusion import FusionParams, acquire_series

pytestmark = pytest.mark.slow


async def test_fusion_snr_finds_the_defects_in_the_ripple_zone_and_passes_a_good_part():
    out = await inspect_scene("fusion-test-2", "fusion-snr")
    assert out["verdict"] == "NOK"
    truth = {(round(t["center_mm"][0]), round(t["center_mm"][1])): t for t in out["truth"]}
    # the part lies face-up (tilt 180° about x): part-frame y is mirrored in the image
    assert truth[(-6, -7)]["detected"] and truth[(-6, -7)]["cnr"] > 20
    assert truth[(7, 8)]["kind"] == "scratch" and truth[(7, 8)]["detected"]
    assert set(out["timings_s"]) >= {"teach", "acquisition", "processing"}
    good = await inspect_scene("fusion-lens-ok#7", "fusion-snr")
    assert good["verdict"] == "OK", good


@pytest.mark.parametrize("method", ["darkfield", "fusion-noise"])
async def test_other_dark_field_methods_run_through_the_drivers(method):
    out = await inspect_scene("fusion-test-2", method)
    assert out["verdict"] in ("OK", "NOK") and len(out["truth"]) == 4
    assert all(math.isfinite(t["cnr"]) for t in out["truth"] if t["cnr"] is not None)


async def _bench():
    bench = SimBench(devices=("camera", "light"))
    await bench.start()
    bench.place_part("fusion-lens-ok")
    await bench.prime()
    drivers = DeviceSet(bench.make_drivers())
    await drivers.connect_all(timeout_s=5.0)
    return bench, drivers


async def test_a_series_is_one_frame_per_channel_with_only_that_source_lit():
    bench, drivers = await _bench()
    try:
        ctx = MethodContext(devices=drivers, bench=bench)
        seen = []
        bench.light_sim.on_change(lambda out: seen.append(out.copy()))
        p = FusionParams.from_recipe({"exposure_us": 40000, "pixel_mm": 0.45})
        acq = await acquire_series(ctx, p)
        series = acq.data["series"]
        assert series.shape == (20, 56, 56) and acq.meta["channels"] == list(range(1, 21))
        lit = [np.flatnonzero(s) for s in seen if s.any()]
        assert [x.tolist() for x in lit] == [[c] for c in range(20)]
        assert not bench.light_sim.output.any()  # dark after the series
        # the frames are the channels: frame c is T[:, c] of the render (plus noise)
        t = bench.camera_render.transport.toarray()
        c = int(np.argmax(t.sum(axis=0)))
        expect = t[:, c].reshape(56, 56)
        assert np.corrcoef(expect.ravel(), series[c].ravel())[0, 1] > 0.9
    finally:
        await drivers.close_all()
        await bench.stop()


@pytest.mark.parametrize("fault", ["channel_fault", "disconnect"])
async def test_light_faults_mid_series_give_a_clear_error_and_a_dark_bench(fault):
    bench, drivers = await _bench()
    try:
        ctx = MethodContext(devices=drivers, bench=bench)
        p = FusionParams.from_recipe({"exposure_us": 40000, "pixel_mm": 0.45})
        await acquire_series(ctx, p)  # renders and connects once
        if fault == "channel_fault":
            bench.inject_fault("light", "channel_fault", channel=7)
            with pytest.raises(DeviceFaultError, match="channel 7") as err:
                await acquire_series(ctx, p)
            assert err.value.device_code == 20 and err.value.device == "light"
        else:
            bench.light_sim.faults.reset_next()  # the next request drops the link
            with pytest.raises(ConnectionLostError, match="light"):
                await acquire_series(ctx, p)
        assert not bench.light_sim.output.any()
    finally:
        await drivers.close_all()
        await bench.stop()


@pytest.mark.parametrize(
    ("acq", "match"),
    [
        ({"channels": [1, 1]}, "channels"),
        ({"channels": [33]}, "channels"),
        ({"intensity_pct": 150}, "intensity_pct"),
        ({"reflection_threshold": 0}, "reflection_threshold"),
        ({"guard_px": 99}, "guard_px"),
        ({"signal_grid": {"pitch_mm": [0, 4], "shape": [5, 5]}}, "signal_grid"),
        ({"signal_grid": {"pitch_mm": [4, 4], "shape": [500, 5]}}, "signal_grid"),
        ({"signal_grid": {"pitch": 4}}, "signal_grid"),
        ({"bogus": 1}, "bogus"),
    ],
)
def test_bad_acquisition_keys_are_refused(acq, match):
    with pytest.raises(ValueError, match=match):
        FusionParams.from_recipe(acq)


async def test_fusion_recipe_through_the_api(tmp_path):
    from station.app import create_app
    from station.settings import REPO_ROOT, load_settings
    from tests.station.conftest import ADMIN, client_for, wait_result

    recipes = tmp_path / "recipes"
    recipes.mkdir()
    shutil.copy(REPO_ROOT / "config" / "recipes" / "lens-fusion-noise.yaml", recipes)
    settings = load_settings(
        tmp_path / "none.yaml", mode="simulator", var_dir=tmp_path / "var",
        recipes_dir=recipes, warm_kernels=False, admin_token=ADMIN,
        simulator={"scene": "fusion-lens-ok", "devices": ["camera", "light"]})
    app = create_app(settings)
    async with client_for(app) as c:
        r = await c.post("/api/v1/recipes/lens-fusion-noise/prepare", params={"wait": "true"})
        assert r.status_code == 200 and r.json()["is_prepared"], r.text
        r = await c.put("/api/v1/sim/part", json={"scene": "fusion-test-2"})
        assert r.status_code == 200, r.text
        r = await c.post("/api/v1/jobs", json={"part_id": "lens-1",
                                                "recipe_id": "lens-fusion-noise"})
        assert r.status_code == 202, r.text
        res = await wait_result(c, r.json()["job_id"])
        assert res["result_state"] == "Completed", res
        assert res["content"]["verdict"] == "NOK"
        assert any(math.dist(d["center_mm"], (-6.0, -7.0)) < 1.0
                   for d in res["content"]["defects"])

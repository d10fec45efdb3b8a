"""Camera methods through the real drivers: LfgClient ↔ LfgSimulator, SimCamera on renders."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from drivers.lfg import LfgClient
from sim.devices.camera import SimCamera
from sim.devices.lfg import LfgSimulator
from station.inspection.decide import decide
from station.inspection.methods import MethodContext, get_method
from station.inspection.recipes import Recipe
from tests.pipeline._cam_sim import scene

CAMERA = {"shape": [64, 64], "pixel_mm": 0.4, "acceptance_deg": 1.0, "samples_per_pixel": 16}
ACQ = {"exposure_us": 8000.0, "pixel_mm": 0.4}


class _Bench:
    """The part under the camera: a render per scene and emitter."""

    def __init__(self):
        self.render = None

    def place(self, name, emitter="lfg"):
        self.render = sim.render_camera(scene(name, camera=CAMERA), emitter)


@pytest.fixture
async def rig():
    bench = _Bench()
    bench.place("lens-biconvex-ok")
    lfg_sim = LfgSimulator(display=(600, 600), lens_grid=(60, 60), lens_pitch_px=0.65 / 0.065,
                           f_ml_mm=3.0, seed=0)
    url = await lfg_sim.start()
    lfg = LfgClient.from_url(url, timeout_s=5.0, heartbeat_s=0)
    def pattern():
        # The generator is the light source only for the lfg setup; area and
        # collimated lights are one always-on emitter.
        return lfg_sim.display if bench.render.emitter_kind == "lfg" else np.ones(1, np.float32)

    cam = SimCamera(lambda: bench.render, pattern, seed=0)
    await lfg.connect(timeout_s=5.0)
    await cam.connect(timeout_s=5.0)

    async def present(scene_name, what):
        bench.place(scene_name)

    ctx = MethodContext(devices={"lfg": lfg, "camera": cam}, bench=None, present=present)
    try:
        yield ctx, bench, cam
    finally:
        await lfg.close()
        await cam.close()
        await lfg_sim.close()


def _recipe(method, **extra):
    return Recipe.model_validate({"id": f"{method}-test", "method": method,
                                  "acquisition": ACQ, **extra})


async def test_inverse_lf_teach_and_inspect_through_the_drivers(rig):
    ctx, bench, _ = rig
    recipe = _recipe("inverse-lf", teach={"reference": "lens-biconvex-ok"})
    method = get_method("inverse-lf")
    steps = []

    async def progress(done, total, text):
        steps.append((done, total))

    taught = await method.teach(ctx, recipe, progress)
    assert int(taught["teach_images"]) == 43 == steps[-1][1] == steps[-1][0]
    assert taught["mask"].mean() > 0.2
    ctx.taught = taught
    for name, expect_defect, expect_reason in (
        ("lens-biconvex-ok", False, False),
        ("lens-biconvex-bubble", True, False),
        ("vial-shift2mm", None, True),
    ):
        bench.place(name)
        acq = await method.acquire(ctx, recipe)
        out = method.process(acq, taught, recipe)
        assert (out.reason is not None) == expect_reason, name
        if expect_defect is not None:
            found = (out.score >= out.threshold) & out.mask
            assert found.any() == expect_defect, name
            if expect_defect:
                truth = bench.render.truth[0].mask
                assert found[truth].any()
        if not expect_reason:
            # Judged with the recipe's edge margin (0.5 mm, default): the margin is the
            # part's own edge, not every gap of the patchy lit-pixel mask (before, it
            # eroded the whole mask away and every part was "OK").
            d = decide(out, recipe, taught)
            assert d.mask.any(), name
            assert (d.verdict == "NOK") == bool(expect_defect), (name, d.reason)


async def test_inverse_lf_acquire_without_teach_names_the_problem(rig):
    from drivers.errors import DeviceConfigError

    ctx, _, _ = rig
    with pytest.raises(DeviceConfigError, match="taught light field"):
        await get_method("inverse-lf").acquire(ctx, _recipe("inverse-lf"))


@pytest.mark.parametrize("method_name,emitter", [("brightfield", "area"),
                                                 ("collimated", "collimated")])
async def test_bright_field_baselines_see_the_central_absorber(rig, method_name, emitter):
    ctx, bench, _ = rig
    bench.place("lens-biconvex-absorber", emitter)
    method = get_method(method_name)
    recipe = _recipe(method_name)
    out = method.process(await method.acquire(ctx, recipe), {}, recipe)
    centre = bench.render.truth[0].mask
    assert out.mask[centre].any()
    assert out.score[centre].max() > 0.5
    if method_name == "collimated":
        # Collimated light through a lens reaches the telecentric camera only near
        # the centre (7.2.1.1): the rest of the part cannot be judged.
        assert out.mask[bench.render.object_mask].mean() < 0.1
        return
    from scipy import ndimage

    far = np.ones_like(out.mask)
    for t in bench.render.truth:
        far &= ~ndimage.binary_dilation(t.mask, iterations=3)
    # Away from the defects the part is as bright as its surroundings.
    assert out.mask[bench.render.object_mask].mean() > 0.9
    assert np.percentile(out.score[out.mask & far], 99) < 0.3

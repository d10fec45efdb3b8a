"""ltm-count / ltm-width and schlieren-cmd through the real drivers (LfgClient as the display)."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from drivers.lfg import LfgClient
from sim.devices.camera import SimCamera
from sim.devices.lfg import LfgSimulator
from station.inspection.methods import MethodContext, get_method
from station.inspection.recipes import Recipe
from tests.pipeline._cam_sim import scene


async def _rig(render):
    """A display simulator shaped like the render's emitter, and a camera on the render."""
    lfg_sim = LfgSimulator(display=render.emitter_shape, lens_grid=(1, 1),
                           lens_pitch_px=float(max(render.emitter_shape)), f_ml_mm=100.0, seed=0)
    url = await lfg_sim.start()
    lfg = LfgClient.from_url(url, timeout_s=5.0, heartbeat_s=0)
    cam = SimCamera(lambda: render, lambda: lfg_sim.display, seed=0, read_noise=5.0)
    await lfg.connect(timeout_s=5.0)
    await cam.connect(timeout_s=5.0)
    return MethodContext(devices={"lfg": lfg, "camera": cam}, bench=None), lfg_sim


def _display_render(name: str, side: int, *, pixel_mm: float, samples_per_pixel: int):
    """``name`` seen by a square camera of ``side`` pixels in front of a 60×60 display."""
    return sim.render_camera(scene(
        name, camera={"shape": [side, side], "pixel_mm": pixel_mm, "acceptance_deg": 1.0,
                      "samples_per_pixel": samples_per_pixel},
        emitters={"display": {"distance_mm": 30.0, "pixels": [60, 60], "pixel_mm": 1.0,
                              "cone_deg": 60.0}}), "display")


async def _close(ctx, lfg_sim):
    await ctx.devices["lfg"].close()
    await ctx.devices["camera"].close()
    await lfg_sim.close()


@pytest.mark.parametrize("mode", ["hadamard", "scan"])
async def test_ltm_count_finds_scattering_bubbles(mode):
    render = _display_render("bubbles-subpixel", 48, pixel_mm=0.3, samples_per_pixel=32)
    ctx, lfg_sim = await _rig(render)
    try:
        recipe = Recipe.model_validate({
            "id": "ltm-test", "method": "ltm-count",
            "acquisition": {"exposure_us": 8000.0, "pixel_mm": 0.3, "blocks": [15, 15],
                            "mode": mode}})
        count = get_method("ltm-count")
        acq = await count.acquire(ctx, recipe)
        assert acq.meta["images"] == (256 if mode == "hadamard" else 226)
        out = count.process(acq, {}, recipe)
        width = get_method("ltm-width").process(acq, {}, recipe)
    finally:
        await _close(ctx, lfg_sim)
    from pipeline.metrics import cnr_of_defects

    masks = [t.mask for t in render.truth if t.mask.any()]
    names = [t.name for t in render.truth if t.mask.any()]
    cnr = dict(zip(names, cnr_of_defects(out.score, masks, valid_mask=out.mask), strict=True))
    # The larger bubbles stand out on this coarse 15x15 source grid.
    assert cnr["r1.5-0"] > 5 and cnr["r1-0"] > 3
    assert np.array_equal(width.images["scatter_width"], out.images["scatter_width"])
    assert out.mask.all()  # without the display's pitch every lit pixel is judged
    assert width.score.max() > 0


async def _schlieren_score(name):
    render = sim.render_camera(scene(
        name,
        camera={"shape": [48, 48], "pixel_mm": 0.5, "acceptance_deg": 0.5,
                "samples_per_pixel": 16},
        emitters={"schlieren": {"distance_mm": 30.0, "focal_mm": 100.0, "aperture_mm": 60.0,
                                "pixels": [41, 41], "pixel_mm": 1.0}}), "schlieren")
    ctx, lfg_sim = await _rig(render)
    try:
        recipe = Recipe.model_validate({
            "id": "schlieren-test", "method": "schlieren-cmd",
            "acquisition": {"exposure_us": 8000.0, "pixel_mm": 0.5, "angular": [7, 7],
                            "max_angle_deg": 6.0, "collimator_focal_mm": 100.0,
                            "display_pixel_mm": 1.0}})
        method = get_method("schlieren-cmd")
        acq = await method.acquire(ctx, recipe)
        assert acq.meta["images"] == 64  # 63 S-matrix images for 49 angles, and the dark frame
        return render, method.process(acq, {}, recipe)
    finally:
        await _close(ctx, lfg_sim)


async def test_schlieren_cmd_map_shows_the_bubble():
    # Like the scanner's CMD, the lens's own bin crossings give a structured score;
    # recipes learn it from good parts (threshold strategy "sigma"). Here: against
    # one good lens.
    _, good = await _schlieren_score("lens-biconvex-ok")
    render, bad = await _schlieren_score("lens-biconvex-bubble")
    centre = render.truth[0].mask
    assert bad.mask[centre].any()
    diff = bad.score - good.score
    ring = np.zeros_like(centre)
    ring[16:32, 16:32] = True
    ring &= ~centre
    from scipy import ndimage

    near = ndimage.binary_dilation(centre, iterations=2)
    ring &= ~near
    # The gradient rises at the bubble's border (its dark core against bright neighbours).
    assert diff[near].max() > 5 * np.std(diff[ring])


def test_ltm_part_mask_from_the_free_field():
    """With the display pitch known, the part is what the undeflected free field encloses."""
    from scipy import ndimage

    from station.inspection.methods.ltm import _part

    render = _display_render("lens-biconvex-bubble", 64, pixel_mm=0.45, samples_per_pixel=16)
    mask = _part(render.transport, render.x_mm, render.y_mm, (60, 60), (60, 60), 1.0)
    obj = render.object_mask
    assert not (mask & ~ndimage.binary_dilation(obj, iterations=2)).any()
    assert mask[ndimage.binary_erosion(obj, iterations=2)].all()

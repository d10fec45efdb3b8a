"""Generator calibration (Alg. 3.1, Fig. 3.4) against the simulator's true central pixels."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from pipeline.lfg_calibration import assign_central_pixels
from tests.pipeline._cam_sim import Frames, coded_series


def _calibration_scene(rotation_deg: float) -> dict:
    # A flat plate does not deflect rays parallel to the axis: the telecentric
    # camera sees the generator as if the field were empty.
    return {
        "name": f"lfg-calibration-rot{rotation_deg:g}",
        "object": {"kind": "plate", "width_mm": 40, "height_mm": 40, "thickness_mm": 1.0},
        "camera": {"shape": [96, 96], "pixel_mm": 0.1, "acceptance_deg": 1.0,
                   "samples_per_pixel": 64},
        "emitters": {"lfg": {"distance_mm": 20.0, "lens_grid": [20, 20], "pitch_mm": 0.65,
                             "lens_diameter_mm": 0.645, "f_ml_mm": 3.0, "display": [210, 210],
                             "display_pixel_mm": 0.0645, "rotation_deg": rotation_deg}},
    }


@pytest.mark.parametrize("rotation_deg", [0.0, 1.0])
def test_recovers_the_simulated_central_pixels(rotation_deg):
    render = sim.render_camera(_calibration_scene(rotation_deg), "lfg")
    u, v, valid, _ = coded_series(Frames(render, seed=0))
    em = render.emitter
    cal = assign_central_pixels(
        u, v, valid, render.x_mm, render.y_mm, lens_grid=tuple(em["lens_grid"]),
        lens_pitch_px=em["lens_pitch_px"], f_ml_mm=em["f_ml_mm"],
        display_shape=render.emitter_shape,
    )
    assert cal.lens_rotation_deg == pytest.approx(rotation_deg, abs=0.1)
    truth = em["central_pixels"]
    idx = em["lens_index"]
    centres = em["lens_centers_mm"]
    half = render.x_mm.max()
    # Lenses whose whole aperture the camera sees and whose centre is on the display.
    seen = np.all(np.abs(centres) < half - 0.4, axis=1) & (truth[:, 0] >= 0)
    got = cal.central_pixels[idx[:, 0], idx[:, 1]]
    match = np.all(got == truth, axis=1)
    # Within 0.15 display pixel of a pixel border (a tenth of the focal spot of the
    # camera's ±1° acceptance) both pixels are equally central (Fig. 3.4): which
    # one is brighter is decided by the render's ray sampling, not the geometry.
    pos = em["lens_centers_px"]
    border = np.min(np.minimum(pos - np.floor(pos), np.ceil(pos) - pos), axis=1)
    clear = seen & (border >= 0.15)
    assert seen.sum() >= 150 and clear.sum() >= 60
    assert match[clear].mean() >= 0.99
    assert match[seen].mean() >= 0.9
    assert cal.usable[idx[seen, 0], idx[seen, 1]].all()
    # Lenses outside the camera's field are reported unusable, not guessed.
    outside = np.abs(centres).max(axis=1) > half + 1.0
    assert not cal.usable[idx[outside, 0], idx[outside, 1]].any()


def test_f_lf_steers_the_beams_of_a_tilted_generator():
    """Thesis 3.4 (Fig. 3.7): request tilted beams with f_LF (Eq. 3.6) and tilt the
    generator by the same angle the other way: the telecentric camera sees them again."""
    from pipeline.lfg_calibration import f_lf

    flat = sim.render_camera(_calibration_scene(0.0), "lfg")
    u, v, valid, _ = coded_series(Frames(flat, seed=0))
    em = flat.emitter
    cal = assign_central_pixels(
        u, v, valid, flat.x_mm, flat.y_mm, lens_grid=tuple(em["lens_grid"]),
        lens_pitch_px=em["lens_pitch_px"], f_ml_mm=em["f_ml_mm"],
        display_shape=flat.emitter_shape)
    # Two display pixels of offset: tan θ = 2 · 0.0645 / 3.
    theta = float(np.degrees(np.arctan(2 * 0.0645 / 3.0)))
    tilted_scene = _calibration_scene(0.0)
    tilted_scene["name"] = "lfg-calibration-tilted"
    tilted_scene["emitters"]["lfg"]["tilt_deg"] = [0.0, theta]
    tilted = sim.render_camera(tilted_scene, "lfg")
    xx, yy = np.meshgrid(flat.x_mm, flat.y_mm)

    def light(render, requested_deg):
        px, ok = f_lf(cal, xx, yy, requested_deg, 0.0)
        pattern = np.zeros(render.emitter_shape, np.float32)
        pattern[px[ok][:, 0], px[ok][:, 1]] = 1.0
        return float(render.image(pattern).mean())

    reference = light(flat, 0.0)  # central pixels, generator aligned
    assert reference > 0.3
    # local -> world rotation about y by +θ: a beam leaves parallel to the camera
    # axis when it is requested at -θ in the generator's frame.
    assert light(tilted, -theta) > 0.6 * reference
    assert light(tilted, 0.0) < 0.1 * reference
    assert light(tilted, +theta) < 0.1 * reference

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

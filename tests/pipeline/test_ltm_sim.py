"""ScatterCount / ScatterWidth on the simulator's bubbles of 0.5, 1.0, 1.5 pixel areas (6.4.2)."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from pipeline import ltm
from pipeline.metrics import cnr_of_defects
from tests.pipeline._cam_sim import FULL_DN, scene

# The transport is read straight from the render, as in the thesis's 6.4.2
# ("no illumination sequence was needed"); the acquisition noise of one
# demultiplexed entry is added to the stored entries and sets the threshold.
ENTRY_SIGMA_DN = 0.6


@pytest.fixture(scope="module")
def features():
    render = sim.render_camera(scene(
        "bubbles-subpixel",
        camera={"shape": [60, 60], "pixel_mm": 0.3, "acceptance_deg": 1.0,
                "samples_per_pixel": 64},
        emitters={"display": {"distance_mm": 30.0, "pixels": [64, 64], "pixel_mm": 60 / 64,
                              "cone_deg": 60.0}}), "display")
    rng = np.random.default_rng(0)
    t = render.transport.copy()
    t.data = t.data * np.float32(FULL_DN) + rng.normal(0, ENTRY_SIGMA_DN, t.data.size).astype(
        np.float32)
    threshold = ltm.noise_threshold(ENTRY_SIGMA_DN, t.shape[1])
    sc, sw = ltm.scatter_features(t, threshold, image_shape=render.image_shape,
                                  emitter_shape=render.emitter_shape, width="chebyshev")
    return render, sc, sw


def test_scatter_count_finds_every_bubble_size(features):
    render, sc, sw = features
    masks = [t.mask for t in render.truth]
    names = [t.name for t in render.truth]
    cnr_sc = dict(zip(names, cnr_of_defects(sc, masks, valid_mask=render.object_mask),
                      strict=True))
    cnr_sw = dict(zip(names, cnr_of_defects(sw, masks, valid_mask=render.object_mask),
                      strict=True))
    for name in names:  # r = 0.5, 1.0, 1.5 pixel areas, three positions each
        assert cnr_sc[name] >= 5, (name, cnr_sc[name])
        assert cnr_sw[name] >= 5, (name, cnr_sw[name])


def test_defect_free_pixels_see_few_display_pixels(features):
    render, sc, _ = features
    clean = render.object_mask.copy()
    for t in render.truth:
        from scipy import ndimage

        clean &= ~ndimage.binary_dilation(t.mask, iterations=2)
    # A defect-free transparent part only redirects the line of sight (4.5): the
    # telecentric stop's ±1° spreads it over about 2x2 display pixels here.
    assert np.median(sc[clean]) <= 5
    worst = max(sc[t.mask].max() for t in render.truth)
    assert worst > 3 * np.percentile(sc[clean], 99)

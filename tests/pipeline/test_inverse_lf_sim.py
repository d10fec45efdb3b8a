"""Inverse light-field illumination on simulator renders (thesis 7.2.1, 7.2.2.2, 7.2.2.3)."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from pipeline import inverse_lf as ilf
from tests.pipeline._cam_sim import Frames, scene, teach_inverse_lf

CAMERA = {"shape": [64, 64], "pixel_mm": 0.4, "acceptance_deg": 1.0, "samples_per_pixel": 16}


def _render(scene_name, **updates):
    return sim.render_camera(scene(scene_name, camera=CAMERA, **updates), "lfg")


@pytest.fixture(scope="module")
def lens_taught():
    frames = Frames(_render("lens-biconvex-ok"), seed=1)
    return teach_inverse_lf(frames)


@pytest.fixture(scope="module")
def vial_taught():
    frames = Frames(_render("vial-ok"), seed=2)
    return teach_inverse_lf(frames)


def _inspect(taught, scene_name, seed=3, **updates):
    field, reference, dark, mask, _ = taught
    render = _render(scene_name, **updates)
    image = Frames(render, seed=seed).snap(field)
    return render, ilf.inspect_inverse_lf(image, reference, mask, dark=dark)


def test_teach_uses_the_coded_series_image_count(lens_taught):
    field, _, _, mask, n_images = lens_taught
    render = _render("lens-biconvex-ok")
    xx, yy = np.meshgrid(render.x_mm, render.y_mm)
    rim = render.object_mask & (np.hypot(xx, yy) > 10.0)
    assert n_images == ilf.teach_image_count((600, 600)) == 2 * (10 + 10) + 3
    assert field.any()
    # The generator's ±6° cannot serve the steep rim of an f = 50 mm lens (7.2.2.2):
    # the centre is inspectable, the rim is not.
    # Some central pixels have no display pixel with the right direction either (7.2.2.2).
    assert mask[24:40, 24:40].mean() > 0.7 and mask[rim].mean() < 0.15


def test_defect_free_part_passes(lens_taught):
    _, res = _inspect(lens_taught, "lens-biconvex-ok", seed=4)
    assert res.reason is None and not res.defects.any()


@pytest.mark.parametrize("name", ["lens-biconvex-bubble", "lens-biconvex-absorber",
                                  "lens-biconvex-shape"])
def test_defects_found_at_their_positions(lens_taught, name):
    _, _, _, mask, _ = lens_taught
    render, res = _inspect(lens_taught, name)
    assert res.reason is None
    seen = 0
    for truth in render.truth:
        inspectable = truth.mask & mask
        if inspectable.sum() < 0.5 * truth.mask.sum():
            continue  # e.g. the bubble at the rim: mostly outside what the generator serves
        seen += 1
        assert res.defects[inspectable].mean() >= 0.3, truth.name
    assert seen >= 1
    # No defect pixels away from the defects.
    near = np.zeros_like(mask)
    for truth in render.truth:
        near |= truth.mask
    from scipy import ndimage

    near = ndimage.binary_dilation(near, iterations=2)
    assert not res.defects[~near].any()


@pytest.mark.parametrize(
    "name,updates",
    [
        ("lens-biconvex-ok", {"pose": {"shift_mm": [2.0, 0.0, 0.0], "tilt_deg": [0.0, 0.0]},
                              "name": "lens-biconvex-shift-x2"}),
        ("lens-biconvex-ior10", {}),
    ],
)
def test_lens_pose_or_type_error_gets_the_global_reason(lens_taught, name, updates):
    _, res = _inspect(lens_taught, name, **updates)
    assert res.reason is not None and res.reason.startswith(ilf.REASON_MISALIGNED)


@pytest.mark.parametrize("name", ["vial-shift2mm", "vial-thickwall"])
def test_vial_shifted_or_wrong_type_gets_the_global_reason(vial_taught, name):
    _, res = _inspect(vial_taught, name)
    assert res.reason is not None and res.reason.startswith(ilf.REASON_MISALIGNED)


def test_reference_vial_passes(vial_taught):
    _, res = _inspect(vial_taught, "vial-ok", seed=5)
    assert res.reason is None and res.dark_area_fraction < 0.01

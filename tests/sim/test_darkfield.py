"""Dark-field emitter set: camera-side sources, Fresnel values, scattering, scene hashes."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from sim.scene import SceneError

CAM = {"shape": [16, 16], "pixel_mm": 0.5, "acceptance_deg": 0.5, "samples_per_pixel": 8}


def _plate(sources, defects=(), **emitter):
    return sim.load_scene({
        "name": "df-plate",
        "object": {"kind": "plate", "width_mm": 20, "height_mm": 20, "thickness_mm": 2,
                   "ior": 1.5},
        "defects": list(defects),
        "camera": CAM,
        "emitters": {"darkfield": {"sources": sources, "source_radius_mm": 3.0,
                                   "distance_mm": 60.0, **emitter}},
    })


def _radius(r):
    xx, yy = np.meshgrid(r.x_mm, r.y_mm)
    return np.hypot(xx, yy)


def test_camera_side_source_sees_the_fresnel_reflection_of_a_flat_surface():
    # A source on the camera's axis (polar 0, radius 3 mm at 60 mm) is seen in the first
    # surface's reflection where the reflected ray points at it (|x| < 3 mm):
    # R = ((n - 1) / (n + 1))^2 = 0.04 at normal incidence; nothing beyond 1.5 radii.
    r = sim.render_camera(_plate([{"polar_deg": 0.0}]), "darkfield", cache=False)
    assert r.transport.shape == (16 * 16, 1) and r.emitter_shape == (1, 1)
    img = r.image(np.ones(1, np.float32))
    rho = _radius(r)
    np.testing.assert_allclose(img[rho < 2.0], 0.04, atol=2e-3)
    assert not img[rho > 5.0].any()


def test_source_behind_on_axis_sees_the_transmission_and_off_axis_is_dark():
    r = sim.render_camera(_plate([{"polar_deg": 180.0}, {"polar_deg": 160.0, "azimuth_deg": 45}]),
                          "darkfield", cache=False)
    t = r.transport.toarray().reshape(16, 16, 2)
    # two surfaces, each transmitting 1 - 0.04, where the straight ray points at it
    np.testing.assert_allclose(t[..., 0][_radius(r) < 2.0], 0.96**2, atol=5e-3)
    assert not t[..., 1][r.object_mask].any()  # dark field: nothing without a defect


def test_a_bubble_scatters_into_a_dark_field_channel():
    bubble = {"kind": "bubble", "name": "b", "center_mm": [0.0, 0.0, 0.0], "radius_mm": 0.6}
    r = sim.render_camera(_plate([{"polar_deg": 160.0}], defects=[bubble]), "darkfield",
                          cache=False)
    img = r.image(np.ones(1, np.float32))
    mask = r.truth[0].mask
    assert mask.any() and img[mask].max() > 0.005
    assert img[~mask].max() == 0.0
    no_scatter = _plate([{"polar_deg": 160.0}], defects=[bubble], scatter_gain=0.0)
    img0 = sim.render_camera(no_scatter, "darkfield", cache=False).image(np.ones(1))
    assert img[mask].sum() > img0[mask].sum()  # the scattering model adds light


def test_default_set_is_twenty_sources_and_leaves_scene_hashes_alone():
    s = sim.load_scene("config/scenes/lens-biconvex-bubble.yaml")
    assert "darkfield" not in s.model_dump(mode="json")["emitters"]
    assert len(s.emitters.darkfield_setup.sources) == 20
    polar = [src.polar_deg for src in s.emitters.darkfield_setup.sources]
    assert min(polar) < 90 < max(polar)  # camera side and behind
    custom = s.with_updates(emitters={"darkfield": {"distance_mm": 50.0}})
    assert custom.hash() != s.hash()
    assert custom.instance(2).emitters.darkfield.distance_mm == 50.0


@pytest.mark.parametrize(
    ("block", "match"),
    [
        ({"sources": []}, "sources"),
        ({"sources": [{"polar_deg": 200}]}, "polar_deg"),
        ({"sources": [{"polar_deg": 10}] * 33}, "sources"),
        ({"distance_mm": 0}, "distance_mm"),
    ],
)
def test_bad_darkfield_blocks_are_refused(block, match):
    with pytest.raises(SceneError, match=match):
        sim.load_scene({"object": {"kind": "plate"}, "emitters": {"darkfield": block}})

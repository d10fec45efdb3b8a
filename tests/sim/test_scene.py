"""Scene model: loading from every source, validation errors naming the key, variation."""

from __future__ import annotations

from pathlib import Path

import pytest

import sim
from sim.scene import SCENES_DIR, SceneError

EXAMPLES = sorted(SCENES_DIR.glob("*.yaml"))


def test_examples_load_and_cover_the_thesis_scenes():
    names = {p.stem for p in EXAMPLES}
    for required in ("lens-biconvex-ok", "lens-biconvex-bubble", "lens-biconvex-absorber",
                     "lens-biconvex-shape", "lens-biconvex-ior10", "lens-biconvex-shift",
                     "gob-particles", "headlamp-features", "doorglass-scratch", "vial-ok",
                     "vial-shift2mm", "vial-thickwall", "lens-cylindrical", "bubbles-subpixel"):
        assert required in names
    kinds = set()
    for path in EXAMPLES:
        scene = sim.load_scene(path)
        assert scene.name == path.stem
        kinds.add(scene.object.kind)
        kinds.update(d.kind for d in scene.defects)
    assert kinds >= {"lens", "plate", "cylinder", "vial", "freeform", "bubble", "absorber",
                     "surface_cut", "scratch", "ior_shift"}


def test_sources_path_name_yaml_text_and_dict_agree():
    path = SCENES_DIR / "lens-biconvex-bubble.yaml"
    a = sim.load_scene(path)
    b = sim.load_scene(str(path))
    c = sim.load_scene("lens-biconvex-bubble")
    d = sim.load_scene(path.read_text())
    e = sim.load_scene(a.model_dump(mode="json"))
    assert a == b == c == d == e
    assert len({x.hash() for x in (a, b, c, d, e)}) == 1
    assert sim.load_scene(a) is a


def test_defaults_render_a_minimal_scene():
    scene = sim.load_scene("object: {kind: lens}\ndefects: []\n")
    assert scene.object.front_radius_mm == pytest.approx(50.6)
    assert scene.scanner.angular == (9, 9)


def test_frozen():
    scene = sim.load_scene({"object": {"kind": "lens"}})
    with pytest.raises(Exception, match="frozen"):
        scene.name = "x"  # type: ignore[misc]


@pytest.mark.parametrize(
    ("data", "key", "reason"),
    [
        ({"object": {"kind": "lens", "front_radius_mm": 5.0}}, "object.front_radius_mm",
         "must exceed"),
        ({"object": {"kind": "lens", "diamter_mm": 5.0}}, "object.diamter_mm", "unknown key"),
        ({"object": {"kind": "teapot"}}, "object", "lens"),
        ({"object": {"kind": "vial", "wall_thickness_mm": 9.0}}, "object.wall_thickness_mm",
         "must be below outer_radius_mm"),
        ({"defects": [{"kind": "bubble", "radius_mm": -1}]}, "defects.0.radius_mm",
         "greater than 0"),
        ({"defects": [{"kind": "ior_shift"}]}, "defects.0.relative", "exactly one"),
        ({"scanner": {"spatial": [0, 4]}}, "scanner.spatial", "greater than or equal to 1"),
        ({"pose": {"shift_mm": [1, 2]}}, "pose.shift_mm", ""),
        ({"object": {"kind": "lens", "center_thickness_mm": 0.5}},
         "object.center_thickness_mm", "edge thickness"),
    ],
)
def test_bad_scenes_name_the_key_and_reason(data, key, reason):
    with pytest.raises(SceneError) as info:
        sim.load_scene(data)
    assert info.value.key.startswith(key)
    assert key in str(info.value)
    assert reason in str(info.value)


def test_yaml_and_file_errors():
    with pytest.raises(SceneError, match="YAML syntax"):
        sim.load_scene("object: {kind: lens\n  bad: [\n")
    with pytest.raises(SceneError, match="not found"):
        sim.load_scene(Path("no-such-scene.yaml"))
    with pytest.raises(SceneError, match="mapping"):
        sim.load_scene("- 1\n- 2\n")


def test_instances_are_seeded_and_distinct():
    scene = sim.load_scene("lens-biconvex-ok")
    a, b, a2 = scene.instance(0), scene.instance(1), scene.instance(0)
    assert a == a2
    assert a != b
    assert a.instance_id == 0 and a.variation.radius_rel_sigma == 0
    assert a.object.front_radius_mm != scene.object.front_radius_mm
    assert abs(a.object.front_radius_mm / scene.object.front_radius_mm - 1) < 0.02
    # the nominal scene is untouched and a scene without variation stays nominal
    nominal = sim.load_scene({"object": {"kind": "lens"}})
    assert nominal.instance(3).object == nominal.object
    with pytest.raises(ValueError, match=r"k=-1"):
        scene.instance(-1)


def test_with_updates_validates():
    scene = sim.load_scene("lens-biconvex-ok")
    moved = scene.with_updates(pose={"shift_mm": (1.0, 0.0, 0.0)})
    assert moved.pose.shift_mm == (1.0, 0.0, 0.0)
    assert moved.object == scene.object
    with pytest.raises(SceneError, match=r"pose\.shift_mm"):
        scene.with_updates(pose={"shift_mm": "x"})


def test_instances_vary_feature_and_undulation_phases():
    gob = sim.load_scene("gob-particles")
    a, b = gob.instance(0), gob.instance(1)
    assert a.object.undulation.phase_deg != b.object.undulation.phase_deg
    lamp = sim.load_scene("headlamp-features")
    phases = {f.phase_deg for k in range(3) for f in lamp.instance(k).object.features}
    assert len(phases) == 3 * len(lamp.object.features)
    assert lamp.instance(2).defects == lamp.defects  # defects stay where they were


def test_large_phase_variation_stays_a_valid_scene_with_the_same_surface():
    # A 30x lot (the stability sweep's variation_scale) draws phases of several hundred
    # degrees: wrapped into (-180, 180] every instance is a valid scene, and the phase
    # is the raw draw modulo 360 (same sine, same surface).
    import math

    import numpy as np

    from sim.scene import wrap_phase_deg

    for name, sigma_key in (("gob-particles", "phase_sigma_deg"),
                            ("headlamp-features", "phase_sigma_deg")):
        scene = sim.load_scene(name)
        big = scene.with_updates(variation={sigma_key: 30 * getattr(scene.variation, sigma_key)})
        phases = []
        for k in range(12):
            part = big.instance(k)  # raised SceneError (phase_deg > 360) before the wrap
            obj = part.object
            phases += [obj.undulation.phase_deg] if getattr(obj, "undulation", None) else []
            phases += [f.phase_deg for f in getattr(obj, "features", ())]
        assert all(-180.0 < p <= 180.0 for p in phases)
        assert max(abs(p) for p in phases) > 90.0  # the draws did spread out
    for raw in (190.0, -190.0, 540.0, -540.0, 900.0, 359.9, -360.0, 180.0, -180.0):
        w = wrap_phase_deg(raw)
        assert -180.0 < w <= 180.0
        assert math.isclose(math.sin(math.radians(w)), math.sin(math.radians(raw)),
                            abs_tol=1e-12)
        assert math.isclose(math.cos(math.radians(w)), math.cos(math.radians(raw)),
                            abs_tol=1e-12)
    # a phase inside the range is returned bit for bit: the x1 lots keep their render keys
    for p in np.random.default_rng(0).uniform(-179.9, 180.0, 50):
        assert wrap_phase_deg(float(p)) == float(p)

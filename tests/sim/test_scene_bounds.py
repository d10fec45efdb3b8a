"""Every size in a scene has an upper bound, NaN/inf are refused, names are never paths."""

from __future__ import annotations

import math

import pytest

import sim
from sim import scene as S
from sim.bench import SimBench
from sim.scene import SceneError

NAN, INF = math.nan, math.inf


@pytest.mark.parametrize(
    ("data", "key", "reason"),
    [
        ({"camera": {"shape": [100000, 100000]}}, "camera.shape", "less than or equal to 4096"),
        ({"camera": {"shape": [4096, 4096], "samples_per_pixel": 16}}, "camera.shape",
         "exceeds the bound"),
        ({"scanner": {"spatial": [5000, 10]}}, "scanner.spatial", "less than or equal to 4096"),
        ({"scanner": {"spatial": [4096, 4096]}}, "scanner.spatial", "rays exceeds the bound"),
        ({"scanner": {"spatial": [4096, 4096], "rays_per_beam": 1, "angular": [64, 64]}},
         "scanner.spatial", "deflection-map values exceed"),
        ({"scanner": {"angular": [65, 3]}}, "scanner.angular", "less than or equal to 64"),
        ({"scanner": {"rays_per_beam": 5000}}, "scanner.rays_per_beam", "less than or equal"),
        ({"emitters": {"display": {"pixels": [5000, 10]}}}, "emitters.display.pixels", "4096"),
        ({"emitters": {"lfg": {"display": [4096, 4096]}}}, "emitters.lfg.display",
         "emitter pixels exceed"),
        ({"emitters": {"lfg": {"lens_grid": [2000, 2]}}}, "emitters.lfg.lens_grid", "1024"),
        ({"emitters": {"schlieren": {"pixels": [4096, 4096]}}}, "emitters.schlieren.pixels",
         "emitter pixels exceed"),
        ({"defects": [{"kind": "bubble"}] * 65}, "defects", "at most 64"),
        ({"object": {"kind": "freeform", "features": [{"kind": "ripple"}] * 65}},
         "object.features", "at most 64"),
        ({"object": {"kind": "lens", "diameter_mm": 1e9}}, "object.diameter_mm",
         "less than or equal"),
        ({"name": "x" * 201}, "name", "at most 200"),
        ({"seed": -1}, "seed", "greater than or equal to 0"),
        # NaN and inf are refused everywhere, bounded or not
        ({"defects": [{"kind": "bubble", "center_mm": [NAN, 0, 0]}]}, "defects.0.center_mm",
         "finite number"),
        ({"defects": [{"kind": "absorber", "absorption_per_mm": INF}]},
         "defects.0.absorption_per_mm", "finite number"),
        ({"pose": {"tilt_deg": [0, NAN]}}, "pose.tilt_deg", "finite number"),
        ({"object": {"kind": "lens", "front_radius_mm": INF}}, "object.front_radius_mm",
         "finite number"),
        ({"scanner": {"focus_z_mm": NAN}}, "scanner.focus_z_mm", "finite number"),
        ({"variation": {"ior_sigma": INF}}, "variation.ior_sigma", "finite number"),
        ({"emitters": {"lfg": {"rotation_deg": NAN}}}, "emitters.lfg.rotation_deg",
         "finite number"),
        # true/false are not numbers (pydantic would read them as 1/0)
        ({"emitters": {"lfg": {"crosstalk": False}}}, "emitters.lfg.crosstalk",
         "expected a number"),
        ({"defects": [{"kind": "bubble", "center_mm": [True, 0, 0]}]}, "defects.0.center_mm",
         "expected a number"),
        ({"camera": {"fresnel": 0}}, "camera.fresnel", "expected true or false"),
        ({"scanner": {"fresnel": "yes"}}, "scanner.fresnel", "expected true or false"),
    ],
)
def test_sizes_are_bounded_and_non_finite_refused(data, key, reason):
    with pytest.raises(SceneError) as info:
        sim.load_scene(data)
    assert info.value.key.startswith(key), info.value
    assert reason in str(info.value), info.value


def test_booleans_stay_allowed_where_a_key_is_a_flag():
    scene = sim.load_scene({"object": {"kind": "lens", "cylindrical": True},
                            "scanner": {"fresnel": True}, "camera": {"fresnel": "reflect"}})
    assert scene.object.cylindrical is True and scene.scanner.fresnel is True
    assert scene.camera.fresnel == "reflect"


def test_every_shipped_scene_is_within_the_bounds():
    for path in sorted(S.SCENES_DIR.glob("*.yaml")):
        sim.load_scene(path)


def test_render_overrides_are_bounded_too():
    with pytest.raises(ValueError, match="less than or equal to 4096"):
        sim.render_scanner({"object": {"kind": "none"}}, spatial=(2000, 5000), cache=False)
    with pytest.raises(ValueError, match="less than or equal to 4096"):
        sim.render_camera({"object": {"kind": "none"}}, "area", shape=(100000, 100000),
                          cache=False)


@pytest.mark.parametrize("name", ["/dev/zero", "../lens", "a/b", "..", ".hidden", "x y",
                                  "lens\nobject: {}", "C:\\x", "", "a" * 101])
def test_names_only_bench_never_reads_a_path(tmp_path, name):
    (tmp_path / "lens.yaml").write_text("name: lens\n")
    bench = SimBench(scenes_dir=tmp_path, devices=(), names_only=True)
    with pytest.raises(SceneError, match="not a plain name"):
        bench.resolve(name)
    with pytest.raises(SceneError, match="not a plain name"):
        S.scene_file(name, tmp_path)


def test_names_only_bench_finds_names_and_refuses_big_or_odd_files(tmp_path):
    (tmp_path / "lens.yaml").write_text("name: lens\n")
    bench = SimBench(scenes_dir=tmp_path, devices=(), names_only=True)
    assert bench.resolve("lens").name == "lens"
    assert bench.resolve("lens.yaml").name == "lens"
    assert bench.resolve("lens#3").instance_id == 3
    assert bench.resolve({"name": "inline"}).name == "inline"
    with pytest.raises(SceneError, match="no scene named 'lens-biconvex-ok'"):
        bench.resolve("lens-biconvex-ok")  # not in scenes_dir: no fallback elsewhere
    with pytest.raises(SceneError, match="more than 9 digits"):
        bench.resolve("lens#1234567890")
    (tmp_path / "big.yaml").write_text("#" * (S.MAX_SCENE_FILE_BYTES + 1))
    with pytest.raises(SceneError, match="more than the bound"):
        bench.resolve("big")
    (tmp_path / "fifo.yaml").symlink_to("/dev/zero")
    with pytest.raises(SceneError, match=r"no scene named|not a regular file"):
        bench.resolve("fifo")

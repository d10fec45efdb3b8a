"""The evaluation's own machinery: suite validation, direct = device acquisition, ROC,
perturbations, breakdown points, reports, charts and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

import sim
from station.evaluation import charts, report
from station.evaluation.acquire import Acquirer, DeviceSession, scanner_acquisition
from station.evaluation.runner import roc_curve
from station.evaluation.stability import _breakdown, perturb_noise, perturb_scene
from station.evaluation.suite import NoiseModel, Suite, Sweep, load_suite
from station.inspection.methods import get_method
from station.inspection.recipes import Recipe


def test_quick_and_full_suites_validate():
    for name in ("quick", "full"):
        suite = load_suite(name)
        assert suite.families and suite.variants
        for fam in suite.families:
            fam.good_scene()
            for part in fam.parts:
                part.load()


def test_suite_errors_name_the_problem(small_suite):
    data = small_suite.model_dump()
    data["sweeps"] = [{"parameter": "shift_x_mm", "family": "nope",
                       "part": {"scene": "lens-biconvex-bubble"}, "values": [0.0]}]
    with pytest.raises(ValueError, match="unknown family 'nope'"):
        Suite.model_validate(data)
    with pytest.raises(ValueError, match="no benchmark suite 'missing'"):
        load_suite("missing")


def test_a_sweep_that_lists_variants_runs_only_those(small_suite):
    from station.evaluation.stability import sweeps_for

    data = small_suite.model_dump()
    part = {"scene": "lens-biconvex-bubble"}
    data["sweeps"] = [{"parameter": "shift_x_mm", "family": "lens", "part": part,
                       "values": [0.0]},
                      {"parameter": "tilt_deg", "family": "lens", "part": part,
                       "values": [0.0], "variants": ["EMD"]}]
    suite = Suite.model_validate(data)
    fam = suite.families[0]
    by_label = {v.label: v for v in suite.variants}
    assert [sw.parameter for _, sw in sweeps_for(suite, by_label["CMD"], fam, direct=True)] \
        == ["shift_x_mm"]
    assert [sw.parameter for _, sw in sweeps_for(suite, by_label["EMD"], fam, direct=True)] \
        == ["shift_x_mm", "tilt_deg"]
    data["stability_variants"] = ["CMD"]
    with pytest.raises(ValueError, match=r"not stability variants: \['EMD'\]"):
        Suite.model_validate(data)


def test_quick_suite_sweeps_the_variation_model_on_gob_and_headlamp():
    # Issue 11: the registered variation model over shift, tilt, lot variation and a
    # noisier acquisition on every family it is judged on, not only the lens.
    suite = load_suite("quick")
    for family in ("lens", "gob", "headlamp"):
        swept = {sw.parameter for sw in suite.sweeps if sw.family == family
                 and (not sw.variants or "CMD k·σ per pixel" in sw.variants)
                 and (not sw.variants or "EMD k·σ per pixel" in sw.variants)}
        assert {"shift_x_mm", "tilt_deg", "variation_scale", "noise_scale"} <= swept, family


async def test_direct_acquisition_equals_the_simulated_scanner():
    # "Direct" is only honest if it is the data the devices deliver: one scan over TCP
    # through the real driver, bit for bit equal to the render plus the same noise draw.
    scene = sim.load_scene("lens-biconvex-bubble")
    acquisition = scanner_acquisition(scene, {"spatial": [12, 12], "angular": [5, 5]})
    recipe = Recipe(id="t", method="cmd", acquisition=acquisition)
    noise = NoiseModel()
    async with DeviceSession(get_method("cmd"), noise, scene, seed=7) as session:
        via_devices = await session.acquire(scene, recipe)
    direct, _ = Acquirer(noise).acquire("cmd", scene, acquisition, (7, 0))
    np.testing.assert_array_equal(via_devices.data["deflection_map"],
                                  direct.data["deflection_map"])


def test_roc_curve_extremes():
    rng = np.random.default_rng(0)
    neg = rng.normal(0, 1, 500)
    sep = roc_curve(neg + 10, neg, 50)
    assert sep["auc"] == pytest.approx(1.0)
    same = roc_curve(neg, neg, 50)
    assert same["auc"] == pytest.approx(0.5)
    assert sep["fpr"][0] == 0 and sep["tpr"][-1] == 1
    with pytest.raises(ValueError, match="defect and background pixels"):
        roc_curve(np.array([]), neg)


def test_perturbations_change_the_scene_and_noise():
    scene = sim.load_scene("lens-biconvex-bubble")
    assert perturb_scene(scene, "shift_x_mm", 2.0).pose.shift_mm[0] == pytest.approx(2.0)
    assert perturb_scene(scene, "tilt_deg", 1.5).pose.tilt_deg[0] == pytest.approx(1.5)
    assert perturb_scene(scene, "ior_rel", 0.1).object.ior == pytest.approx(1.51509 * 1.1)
    assert all(d.radius_mm == 0.1 for d in perturb_scene(scene, "defect_radius_mm", 0.1).defects)
    ok = sim.load_scene("lens-biconvex-ok")
    assert perturb_scene(ok, "variation_scale", 3.0).variation.radius_rel_sigma == \
        pytest.approx(3 * ok.variation.radius_rel_sigma)
    n = perturb_noise(NoiseModel(), "noise_scale", 2.0)
    assert n.full_well_e == pytest.approx(5000.0) and n.read_noise_counts == pytest.approx(3.0)
    assert perturb_noise(NoiseModel(), "laser_drift", 0.2).laser_drift == 0.2
    with pytest.raises(ValueError, match="unknown sweep parameter"):
        perturb_scene(scene, "wobble", 1.0)


def _point(value, frr, cnr, found):
    return {"value": value, "reject_rate": frr, "cnr_all": cnr, "found_all": found}


def test_breakdown_is_relative_to_nominal():
    sweep = Sweep(parameter="shift_x_mm", family="lens",
                  part={"scene": "lens-biconvex-bubble"}, values=(0, 1, 2))
    # A defect never seen at nominal cannot be lost: no breakdown from it.
    assert _breakdown(sweep, [_point(0, 0, [1.0], [False]), _point(1, 0, [1.0], [False])]) \
        is None
    b = _breakdown(sweep, [_point(0, 0, [9.0], [True]), _point(1, 0, [6.0], [True]),
                           _point(2, 0, [3.0], [True])])
    assert b["value"] == 2 and "Rose" in b["why"]
    b = _breakdown(sweep, [_point(0, 0, [9.0], [True]), _point(1, 0.5, [9.0], [True])])
    assert b["value"] == 1 and "false-reject" in b["why"]
    ior = sweep.model_copy(update={"parameter": "ior_rel"})
    assert _breakdown(ior, [_point(0, 0, [9.0], [True]), _point(1, 1.0, [9.0], [True])]) is None


def test_report_and_charts_from_a_run(small_accuracy, tmp_path):
    md = report.accuracy_markdown(small_accuracy)
    assert "| CMD |" in md and "grey-absorber (absorber)" in md
    thesis = report.thesis_markdown(small_accuracy)
    assert "6.1.3.1" in thesis and "4.87" in thesis
    report.write_json(tmp_path / "a.json", small_accuracy)
    assert json.loads((tmp_path / "a.json").read_text())["suite"] == "test-small"
    for draw, name in [(charts.accuracy_speed, "a.png"), (charts.roc, "r.png")]:
        path = draw(small_accuracy, tmp_path / name)
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert path.stat().st_size < 300_000


def test_station_bench_accuracy_cli(tmp_path, capsys):
    from station.cli import main

    suite = tmp_path / "tiny.yaml"
    suite.write_text("""
name: tiny
scanner: {spatial: [24, 24], angular: [3, 3]}
families:
  - {name: lens, good: lens-biconvex-ok, teach_parts: 2, lot_parts: 1,
     parts: [{scene: lens-biconvex-shape}]}
variants: [{label: CMD, method: cmd}, {label: future, method: no-such-method}]
sweeps:
  - {parameter: shift_x_mm, family: lens, part: {scene: lens-biconvex-shape},
     values: [0.0, 1.0], lot_parts: 1}
""")
    assert main(["bench", "accuracy", "--suite", str(suite), "--out", str(tmp_path), "-q"]) == 0
    out = capsys.readouterr().out
    assert "| CMD |" in out and "future (`no-such-method`): method not registered" in out
    assert "### Image fusion" not in out  # the fusion bench runs after the shipped suites only
    assert (tmp_path / "accuracy.json").is_file() and (tmp_path / "accuracy_speed.png").is_file()
    assert main(["bench", "stability", "--suite", str(suite), "--out", str(tmp_path),
                 "-q"]) == 0
    out = capsys.readouterr().out
    assert "**shift_x_mm**" in out and "**Breakdown points**" in out
    assert (tmp_path / "stability.png").is_file()


def test_runs_are_deterministic_except_timings(small_suite, small_accuracy):
    from station.evaluation.runner import run_accuracy

    def strip(acc):
        return [{k: v for k, v in r.items() if not k.startswith("process_s")}
                | {"parts": [{k: v for k, v in p.items() if k != "process_s"}
                             for p in r["parts"]]} for r in acc["rows"]]

    again = run_accuracy(small_suite.model_copy(update={"variants": small_suite.variants[:1]}))
    assert strip(again) == strip(small_accuracy)[:1]


def _tiny_sweep_suite(name: str, sweeps: list[dict]) -> Suite:
    """A 16×16 lens suite of one taught-σ CMD variant (2 teach parts, 1 lot part) with
    ``sweeps`` on the bubble lens (each sweep's family, part and lot filled in)."""
    return Suite.model_validate({
        "name": name, "scanner": {"spatial": [16, 16], "angular": [3, 3]},
        "families": [{"name": "lens", "good": "lens-biconvex-ok", "teach_parts": 2,
                      "lot_parts": 1, "parts": [{"scene": "lens-biconvex-bubble"}]}],
        "variants": [{"label": "k", "method": "cmd",
                      "threshold": {"strategy": "sigma", "k": 8, "per_pixel": True}}],
        "sweeps": [{"family": "lens", "part": {"scene": "lens-biconvex-bubble"},
                    "lot_parts": 1, **sw} for sw in sweeps]})


async def test_a_reteach_sweep_prepares_the_recipe_on_each_values_lot(monkeypatch):
    # reteach: for each value the recipe is taught again on that value's good parts (a
    # plant teaches on its own lot); without it the recipe stays taught on the nominal lot.
    from station.evaluation import stability
    from station.evaluation.runner import VariantRunner

    suite = _tiny_sweep_suite("tiny-reteach", [
        {"parameter": "variation_scale", "values": [1.0, 30.0], "reteach": reteach}
        for reteach in (False, True)])
    taught_on: list[list[float]] = []
    teach = VariantRunner.teach

    async def spy(self, progress=None, *, scenes=None, noise=None):
        await teach(self, scenes=scenes, noise=noise)
        taught_on.append([s.object.front_radius_mm for s in
                          (scenes or [self.good.instance(k) for k in range(2)])])

    monkeypatch.setattr(VariantRunner, "teach", spy)
    result = await stability.run_stability_async(suite)
    good = suite.families[0].good_scene()
    nominal = [good.instance(k).object.front_radius_mm for k in range(2)]
    wide = stability.perturb_scene(good, "variation_scale", 30.0)
    widened = [wide.instance(k).object.front_radius_mm for k in range(2)]
    # taught once on the nominal lot for the drift sweep; the re-taught sweep teaches
    # per value (x1: the nominal lot again, x30: the x30 lot's own teach parts)
    assert taught_on == [nominal, nominal, widened]
    assert [sw["reteach"] for sw in result["sweeps"]] == [False, True]
    drift, own = (sw["curves"][0]["points"] for sw in result["sweeps"])
    assert drift[0]["reject_rate"] == own[0]["reject_rate"]
    assert "re-taught" in report.stability_markdown(result)


async def test_a_sweep_with_its_own_scanner_keys_teaches_and_judges_with_them(monkeypatch):
    # ``scanner`` on a sweep: teach, lot and part acquired with those keys (a field that
    # holds a more varied lot), taught again for the sweep; the family's other sweeps keep
    # the family's acquisition. Reported with the keys in words.
    from station.evaluation import stability
    from station.evaluation.runner import VariantRunner

    suite = _tiny_sweep_suite("tiny-scanner", [
        {"parameter": "shift_x_mm", "values": [0.0], **extra}
        for extra in ({}, {"scanner": {"spatial": [20, 20]}},
                      {"scanner": {"spatial": [20, 20]}, "reteach": True})])
    shapes: list[tuple[str, tuple[int, ...]]] = []
    run_part, teach = VariantRunner.run_part, VariantRunner.teach

    async def spy_part(self, scene, part_key, k=0, **kw):
        out = await run_part(self, scene, part_key, k, **kw)
        shapes.append((part_key, tuple(self.acquisition["spatial"]),
                       tuple((kw.get("part_scanner") or {}).get("spatial", ()))))
        return out

    async def spy_teach(self, progress=None, *, scenes=None, noise=None):
        shapes.append(("teach", tuple(self.acquisition["spatial"]), ()))
        await teach(self, scenes=scenes, noise=noise)

    monkeypatch.setattr(VariantRunner, "run_part", spy_part)
    monkeypatch.setattr(VariantRunner, "teach", spy_teach)
    result = await stability.run_stability_async(suite)
    lot, part = "sweep-lot-shift_x_mm", "sweep-part-shift_x_mm"
    assert shapes == [
        ("teach", (16, 16), ()),  # the family's recipe, taught once
        (lot, (16, 16), ()), (part, (16, 16), ()),
        ("teach", (20, 20), ()),  # the sweep's own acquisition, taught on the nominal lot
        (lot, (20, 20), ()), (part, (20, 20), (20, 20)),
        ("teach", (20, 20), ()),  # re-taught on the value's lot (no nominal teach first)
        (lot, (20, 20), ()), (part, (20, 20), (20, 20))]
    assert [sw.get("scanner") for sw in result["sweeps"]] == [None, {"spatial": [20, 20]},
                                                              {"spatial": [20, 20]}]
    assert "shift_x_mm, 20×20 samples" in report.stability_markdown(result)


async def test_a_sweeps_hostile_scanner_keys_are_named_and_the_variant_left_out():
    # The keys are the scanner recipe's acquisition keys, with its bounds: out-of-range
    # or unknown ones leave the variant "not evaluated" with the recipe's error.
    from station.evaluation import stability

    suite = _tiny_sweep_suite("tiny-hostile", [
        {"parameter": "shift_x_mm", "values": [0.0],
         "scanner": {"spatial": [-5, 10**9], "bogus": 1}}])
    result = await stability.run_stability_async(suite)
    [why] = [m["why"] for m in result["missing"] if m["variant"] == "k"]
    assert "acquisition.spatial.0" in why and "acquisition.spatial.1" in why
    assert "acquisition.bogus" in why and "Extra inputs are not permitted" in why


def test_the_placement_sweep_draws_each_parts_own_shift_and_tilt():
    scene = sim.load_scene("lens-biconvex-ok")
    assert perturb_scene(scene, "placement", 0.0, index=3).pose == scene.pose
    poses = [perturb_scene(scene, "placement", 1.0, index=k).pose for k in range(40)]
    assert poses[7] == perturb_scene(scene, "placement", 1.0, index=7).pose  # by the index
    shifts = np.array([p.shift_mm[:2] for p in poses])
    tilts = np.array([p.tilt_deg for p in poses])
    assert np.abs(shifts).max() <= 2.0 and np.abs(tilts).max() <= 5.0
    assert np.abs(shifts).max() > 1.5 and np.abs(tilts).max() > 4.0  # the full range
    assert len({tuple(s) for s in shifts}) == 40  # every part its own placement
    half = perturb_scene(scene, "placement", 0.5, index=7, placement=(1.0, 2.0)).pose
    assert np.abs(half.shift_mm[:2]).max() <= 0.5 and np.abs(half.tilt_deg).max() <= 1.0
    assert perturb_scene(scene, "teach_parts", 8.0) == scene
    part = {"scene": "lens-biconvex-bubble"}
    with pytest.raises(ValueError, match="reteach: true"):
        Sweep.model_validate({"parameter": "teach_parts", "family": "lens", "part": part,
                              "values": [4, 8]})
    with pytest.raises(ValueError, match="whole numbers"):
        Sweep.model_validate({"parameter": "teach_parts", "family": "lens", "part": part,
                              "values": [4.5], "reteach": True})


async def test_a_lot_size_sweep_teaches_on_the_first_n_parts_and_judges_past_them(monkeypatch):
    from station.evaluation import stability
    from station.evaluation.runner import VariantRunner

    suite = _tiny_sweep_suite("tiny-lot-size", [
        {"parameter": "teach_parts", "values": [2, 3], "reteach": True},
        {"parameter": "placement", "values": [0.0, 1.0], "reteach": True}])
    taught_on: list[int] = []
    judged: list[int] = []
    teach, run_part = VariantRunner.teach, VariantRunner.run_part

    async def spy_teach(self, progress=None, *, scenes=None, noise=None):
        await teach(self, scenes=scenes, noise=noise)
        taught_on.append(len(scenes) if scenes is not None else -1)

    async def spy_part(self, scene, kind, index, **kw):
        if kind.startswith("sweep-lot"):
            judged.append(index)
        return await run_part(self, scene, kind, index, **kw)

    monkeypatch.setattr(VariantRunner, "teach", spy_teach)
    monkeypatch.setattr(VariantRunner, "run_part", spy_part)
    result = await stability.run_stability_async(suite)
    # nominal teaching, then n = 2 and n = 3 re-taught, then the placement lot twice
    assert taught_on == [-1, 2, 3, 2, 2]
    assert judged[:2] == [3, 3]  # the judged lot lies past the largest teach lot
    assert [sw["parameter"] for sw in result["sweeps"]] == ["teach_parts", "placement"]
    assert all(len(sw["curves"][0]["points"]) == 2 for sw in result["sweeps"])
    assert "placement" in report.stability_markdown(result)

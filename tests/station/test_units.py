"""Unit tests: ISO 10110 tolerance, decide step, settings, state machine, webhook signing."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.part import part_mask
from station.errors import StateError
from station.inspection import tolerance as iso
from station.inspection.decide import decide, inspectable_mask
from station.inspection.methods import Processed, method_names
from station.inspection.recipes import MaskSpec, Recipe
from station.line.webhooks import sign
from station.settings import load_settings
from station.state import State, StateMachine


# ---------------------------------------------------------------- ISO 10110
def test_parse_codes():
    t = iso.parse(["1/3×0.16", "5/2x0.1;L1*0.004"])
    assert [(c.kind, c.count, c.grade_mm) for c in t.codes] == [
        ("inclusions", 3, 0.16), ("surface", 2, 0.1), ("long", 1, 0.004)]
    assert t.text == "1/3×0.16; 5/2×0.1; L1×0.004"
    assert t.codes[0].total_area_mm2 == pytest.approx(3 * 0.16**2)


@pytest.mark.parametrize("bad", ["3/2×0.1", "1/2", "1/x×0.1", "L×0.1", "", "1/2×0"])
def test_parse_rejects(bad):
    with pytest.raises(ValueError, match=r"ISO 10110|empty|> 0"):
        iso.parse(bad)


def d(grade, length=None):
    area = grade**2
    length = grade if length is None else length
    return {"area_mm2": area, "grade_mm": grade, "length_mm": length, "width_mm": area / length}


def test_evaluate_grade_count_and_area_substitution():
    tol = iso.parse("1/2×0.25")
    assert iso.evaluate(tol, [])[0] is True
    assert iso.evaluate(tol, [d(0.25), d(0.25)])[0] is True
    ok, reason, _ = iso.evaluate(tol, [d(0.3)])
    assert not ok and "grade 0.300 mm, above 0.25 mm" in reason
    # Eight defects of half the grade have the area of two full ones: allowed ...
    assert iso.evaluate(tol, [d(0.125)] * 8)[0] is True
    # ... nine are not.
    ok, reason, res = iso.evaluate(tol, [d(0.125)] * 9)
    assert not ok and "exceed" in reason and res[0].counted == 9


def test_reason_numbers_defects_from_one_as_the_screen_does():
    # The reason names defects as the dashboard's table and outlines number them: 1, 2, …
    # (the result's ``tolerance[].defects`` stay 0-based indices into ``defects``).
    ok, reason, res = iso.evaluate(iso.parse("1/2×0.25"), [d(0.1), d(0.3)])
    assert not ok and reason.startswith("defect #2 has grade 0.300 mm")
    assert res[0].defects == [0, 1]
    wide = {"area_mm2": 0.1, "grade_mm": 0.3, "length_mm": 5.0, "width_mm": 0.02}
    ok, reason, _ = iso.evaluate(iso.parse("5/1×0.5;L1×0.01"), [wide])
    assert not ok and reason.startswith("long scratch #1 is")


def test_evaluate_min_grade_fraction_and_long_scratches():
    tol = iso.parse("5/1×0.1;L1×0.01", min_grade_fraction=0.2)
    tiny = [d(0.01)] * 50  # below 0.2·A: negligible
    assert iso.evaluate(tol, tiny)[0] is True
    scratch = {"area_mm2": 0.03, "grade_mm": 0.173, "length_mm": 5.0, "width_mm": 0.006}
    assert iso.evaluate(tol, [scratch])[0] is True  # judged by L, not by its area
    wide = {**scratch, "width_mm": 0.02}
    ok, reason, _ = iso.evaluate(tol, [wide])
    assert not ok and "long scratch" in reason
    ok, reason, _ = iso.evaluate(tol, [scratch, scratch])
    assert not ok and "2 long scratches" in reason


# ---------------------------------------------------------------- decide
def _processed(spots):
    rng = np.random.default_rng(0)
    score = rng.normal(1.0, 0.05, (40, 50)).astype(np.float32)
    for r, c in spots:
        score[r : r + 3, c : c + 3] = 4.0
    x = np.arange(50) * 0.2 - 5.0
    y = np.arange(40) * 0.2 - 4.0
    return Processed(score, x, y, np.ones((40, 50), bool))


def test_decide_mad_finds_defects_in_mm():
    recipe = Recipe(id="r", method="cmd", threshold={"strategy": "mad", "k": 8},
                    masks={"object_only": False}, tolerance="1/1×0.6")
    dec = decide(_processed([(10, 20)]), recipe, {})
    assert dec.verdict == "OK" and len(dec.defects) == 1
    (dd,) = dec.defects
    assert dd["center_mm"] == pytest.approx([-5 + 21 * 0.2, -4 + 11 * 0.2], abs=1e-6)
    assert dd["area_mm2"] == pytest.approx(9 * 0.04)
    assert dd["grade_mm"] == pytest.approx(0.6, abs=1e-4)
    recipe2 = recipe.model_copy(update={"tolerance": ("1/1×0.6",)})
    dec2 = decide(_processed([(10, 20), (30, 40)]), recipe2, {})
    assert dec2.verdict == "NOK" and "exceed" in dec2.reason


def test_decide_sigma_needs_teaching_and_excludes_regions():
    recipe = Recipe(id="r", method="cmd", threshold={"strategy": "sigma", "k": 5},
                    masks={"object_only": False}, tolerance="1/1×0.1")
    with pytest.raises(ValueError, match="prepare the recipe"):
        decide(_processed([]), recipe, {})
    taught = {"score_mean": np.ones((40, 50), np.float32),
              "score_std": np.full((40, 50), 0.05, np.float32)}
    assert decide(_processed([]), recipe, taught).verdict == "OK"
    p = _processed([(10, 20)])
    assert decide(p, recipe, taught).verdict == "NOK"
    masked = recipe.model_copy(update={"masks": MaskSpec(object_only=False, exclude=(
        {"circle_mm": (-0.8, -1.8, 0.6)},))})
    assert decide(p, masked, taught).verdict == "OK"


def test_global_reason_decides():
    p = _processed([])
    p.reason = "no part found in the field"
    recipe = Recipe(id="r", method="cmd", masks={"object_only": False})
    dec = decide(p, recipe, {})
    assert (dec.verdict, dec.reason) == ("NOK", "no part found in the field")


def test_edge_margin_and_part_mask():
    bg = np.ones((30, 30), bool)
    yy, xx = np.mgrid[:30, :30]
    bg[(yy - 15) ** 2 + (xx - 15) ** 2 < 100] = False
    bg[15, 15] = True  # the part's centre lets light through undeflected too
    part = part_mask(bg)
    assert part[15, 15] and not part[0, 0] and part.sum() == ((yy - 15) ** 2 + (xx - 15) ** 2
                                                             < 100).sum()
    axis = np.arange(30) * 0.5
    inner = inspectable_mask(part, axis, axis, MaskSpec(edge_margin_mm=1.0))
    assert inner[15, 15] and not inner[15, 6] and inner.sum() < part.sum()
    assert part_mask(np.zeros((5, 5), bool)).all()  # a part larger than the field


def test_processed_validates_shapes():
    with pytest.raises(ValueError, match="mask shape"):
        Processed(np.zeros((4, 5), np.float32), np.arange(5.0), np.arange(4.0),
                  np.ones((5, 4), bool))


# ---------------------------------------------------------------- recipes, settings
def test_recipe_validation_messages():
    with pytest.raises(ValueError, match="unknown method 'nope'"):
        Recipe(id="r", method="nope")
    with pytest.raises(ValueError, match="needs 'value'"):
        Recipe(id="r", method="cmd", threshold={"strategy": "fixed"})
    with pytest.raises(ValueError, match="ISO 10110"):
        Recipe(id="r", method="cmd", tolerance="7/1×0.1")
    assert {"cmd", "emd", "euclidean", "psd"} <= set(method_names())


def test_shipped_recipes_load():
    from station.inspection.recipes import load_recipe_dir
    from station.settings import REPO_ROOT

    recipes = load_recipe_dir(REPO_ROOT / "config" / "recipes")
    for rid, method in (("lens-cmd", "cmd"), ("lens-emd", "emd"),
                        ("lens-euclidean", "euclidean"), ("lens-psd", "psd")):
        assert recipes[rid].method == method and recipes[rid].needs_teach


def test_settings_env_override_and_errors(tmp_path, monkeypatch):
    cfg = tmp_path / "station.yaml"
    cfg.write_text("port: 9000\njobs: {queue_size: 4}\n")
    monkeypatch.setenv("STATION_JOBS__QUEUE_SIZE", "3")
    s = load_settings(cfg)
    assert s.port == 9000 and s.jobs.queue_size == 3
    cfg.write_text("port: 9000\njobs: {queue_sise: 4}\n")
    with pytest.raises(ValueError, match=r"jobs\.queue_sise: Extra inputs"):
        load_settings(cfg)
    cfg.write_text("port: [1\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        load_settings(cfg)
    monkeypatch.setenv("STATION_ADMIN_TOKEN", "from-the-environment-123")
    cfg.write_text("{}")
    assert load_settings(cfg).admin_token == "from-the-environment-123"


# ---------------------------------------------------------------- state machine
def test_state_machine_rules_and_events():
    seen = []
    sm = StateMachine(lambda old, new, why: seen.append((old.value, new.value)))
    with pytest.raises(StateError, match="cannot run job in state Preoperational"):
        sm.require("run_job")
    sm.initialized(any_prepared=False)
    sm.require("prepare")
    sm.fault("laser_fault", "laser off", "scanner")
    assert sm.state is State.ERROR and sm.conditions[0].device == "scanner"
    with pytest.raises(StateError) as exc:
        sm.require("prepare")
    assert exc.value.status_code == 409 and "Error" in str(exc.value)
    sm.require("reset")
    sm.clear("scanner")
    assert sm.conditions == []
    assert seen == [("Preoperational", "Initialized"), ("Initialized", "Error")]


# ---------------------------------------------------------------- webhooks
def test_standard_webhooks_signature_reference_vector():
    # The test vector of the Standard Webhooks reference libraries.
    sig = sign("whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw", "msg_p5jXN8AQM9LWM0D4loKWxJek",
               1614265330, b'{"test": 2432232314}')
    assert sig == "v1,g0hM9SsE+OTPJTGt/tmIKtSyZlE3uFJELVlNIOLJ1OE="


@pytest.mark.parametrize("method", ["cmd", "emd", "euclidean"])
def test_scanner_score_is_in_beam_power_units(method):
    """The gradient runs on raw counts and is rescaled: equal to the gradient of fractions."""
    from pipeline.gradient import deflection_gradient
    from station.inspection.methods import Acquisition, get_method

    rng = np.random.default_rng(0)
    counts = rng.integers(0, 4096, (12, 10, 3, 3)).astype(np.uint16)
    x, y = np.arange(10.0), np.arange(12.0)
    recipe = Recipe(id="r", method=method, acquisition={"spatial": [12, 10]})
    p = get_method(method).process(Acquisition({"deflection_map": counts}, x, y,
                                               meta={"bit_depth": 12}), {}, recipe)
    want = deflection_gradient(counts.astype(np.float64) / 4095, distance=method)
    np.testing.assert_allclose(p.score, want, rtol=2e-4, atol=1e-6)


def test_hardware_example_builds_the_real_drivers():
    from drivers.psd import PsdDevice
    from drivers.scanner import ScannerDevice
    from station.runtime.rig import _hardware_drivers
    from station.settings import REPO_ROOT

    s = load_settings(REPO_ROOT / "deploy" / "hardware.yaml")
    assert s.mode == "hardware" and s.webhooks == ()  # the example ships none (issue 25)
    devices = _hardware_drivers(s)
    assert isinstance(devices["scanner"], ScannerDevice)
    assert isinstance(devices["psd"], PsdDevice)
    with pytest.raises(ValueError, match="exactly one of 'host'"):
        load_settings(REPO_ROOT / "deploy" / "hardware.yaml",
                      devices={"psd": {"serial_port": "/dev/ttyUSB1"}})  # and host


def test_store_retention_and_crash_recovery(tmp_path):
    import os
    import time

    from station.store import Store

    store = Store(tmp_path).open()
    now = time.time()
    for job, age_days in (("old", 30), ("new", 1)):
        store.insert_job({"job_id": job, "part_id": job, "recipe_id": "r", "recipe_version": 1,
                          "created_at": now - age_days * 86400})
        store.finish_job(job, "Completed", "OK", None, {"defects": []})
        folder = store.artifact_dir(job)
        folder.mkdir()
        (folder / "score.npy").write_bytes(b"x")
        os.utime(folder, (now - age_days * 86400,) * 2)
    store.insert_job({"job_id": "flight", "part_id": "f", "recipe_id": "r", "recipe_version": 1,
                      "created_at": now})
    # Results are kept 60 days, artifacts 7: only old's artifacts go.
    assert store.apply_retention(keep_results_days=60, keep_artifacts_days=7) == 1
    assert not store.artifact_dir("old").exists() and store.artifact_dir("new").exists()
    assert store.get_result("old")["result_state"] == "Completed"
    store.close()
    reopened = Store(tmp_path).open()  # as after a crash with "flight" still Processing
    assert reopened.aborted_at_open == ["flight"]
    assert reopened.get_result("flight")["result_state"] == "Aborted"
    assert reopened.get_result("new")["content"] == {"defects": []}  # content as written
    reopened.close()


async def test_event_stream_replays_history_and_ends_on_stop():
    import asyncio

    from station.events import EventBus

    bus = EventBus(history=4)
    for i in range(6):
        bus.publish("Tick", n=i)
    stop = asyncio.Event()
    chunks: list[str] = []

    async def read():
        async for chunk in bus.stream(after=3, stop=stop, heartbeat_s=0.05):
            chunks.append(chunk)

    reader = asyncio.create_task(read())
    await asyncio.sleep(0.12)  # at least one heartbeat
    stop.set()
    bus.publish("StationStopping")
    await asyncio.wait_for(reader, 2)
    events = [c for c in chunks if c.startswith("id:")]
    assert [e.split("\n")[0] for e in events] == ["id: 4", "id: 5", "id: 6", "id: 7"]
    assert "event: StationStopping" in events[-1]
    assert ": keep-alive\n\n" in chunks

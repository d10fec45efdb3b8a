"""The acquisition quality gate (issue 29, part 3): beyond the recipe's limits (noise
over the taught level, beam power under the taught) a part is NOK "acquisition degraded:"
with the measured figure and no defect list, never OK; below them it is judged as
taught; degraded rejects are counted apart from defect rejects."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from station.inspection.decide import decide
from station.inspection.methods.scanner import _beam_power
from station.inspection.quality import DEGRADED, QualitySpec, degraded_reason
from station.inspection.recipes import Recipe
from station.runtime.metrics import Metrics
from tests.station.test_variation_noise import _part, _teach


def _recipe(**quality) -> Recipe:
    """The shipped default: k·σ as taught, no widening, the gate on."""
    return Recipe(id="r", method="cmd", masks={"edge_margin_mm": 0.6},
                  threshold={"strategy": "sigma", "k": 8, "per_pixel": True, "dilate_px": 1},
                  tolerance="1/1×0.3", **({"quality": quality} if quality else {}))


def _with_power(part, power: float):
    return dataclasses.replace(part, quality={"beam_power": power})


@pytest.mark.parametrize("noise", [2.0, 4.0, 8.0])
def test_a_noisier_acquisition_is_degraded_not_defective(noise):
    recipe = _recipe(max_noise=1.5)
    taught = _teach(recipe)
    for seed in range(3):
        for spot in (0.0, 3.0):  # a good part and a defective one: neither is OK
            d = decide(_part(seed, noise=noise, spot=spot), recipe, taught)
            assert d.verdict == "NOK" and d.degraded
            assert d.reason.startswith(DEGRADED) and "noise" in d.reason
            assert d.defects == [] and d.tolerance == []
            q = d.content()["acquisition_quality"]
            assert q["degraded"] is True
            assert q["noise_level"] == pytest.approx(noise, rel=0.3)
            figure = float(re.search(r"noise ([0-9.]+)×", d.reason).group(1))
            assert figure == pytest.approx(q["noise_level"], abs=0.01)  # the measured one


def test_below_the_limit_the_decision_stays_as_taught():
    recipe, off = _recipe(), _recipe(enabled=False)
    taught = _teach(recipe)
    for seed in range(4):
        for spot in (0.0, 3.0):
            part = _part(seed, noise=1.2, spot=spot)
            d, d_off = decide(part, recipe, taught), decide(part, off, taught)
            assert not d.degraded
            assert (d.verdict, d.reason, len(d.defects)) == (d_off.verdict, d_off.reason,
                                                            len(d_off.defects))
            assert d.verdict == ("NOK" if spot else "OK")
            assert d.content()["acquisition_quality"]["degraded"] is False


def test_laser_power_under_the_taught_is_degraded():
    recipe = _recipe()
    taught = {**_teach(recipe), "acq_power": np.asarray(0.5)}
    ok = decide(_with_power(_part(1), 0.45), recipe, taught)  # 90 %: judged
    assert ok.verdict == "OK" and ok.content()["acquisition_quality"] == {
        "degraded": False, "noise_level": pytest.approx(1.0, abs=0.3), "beam_power_ratio": 0.9}
    low = decide(_with_power(_part(1, spot=3.0), 0.35), recipe, taught)  # 70 %
    assert low.verdict == "NOK" and low.degraded
    assert low.reason.startswith(f"{DEGRADED} laser power 70 %")
    assert low.content()["acquisition_quality"]["found_defects"] == 1
    # the limit is the recipe's
    lenient = _recipe(min_power=0.6)
    assert decide(_with_power(_part(1), 0.35), lenient, taught).verdict == "OK"


def test_the_gate_never_turns_a_reject_into_ok():
    # Whatever the figures, the gate only ever answers NOK.
    spec = QualitySpec()
    assert degraded_reason(spec, 0.0, power=0.1, taught_power=0.5).startswith(DEGRADED)
    assert degraded_reason(spec, 0.0, power=0.5, taught_power=0.5) is None
    assert degraded_reason(QualitySpec(enabled=False), 0.0, power=0.1, taught_power=0.5) is None
    recipe = _recipe()
    taught = _teach(recipe)
    d = decide(_part(2, spot=3.0), recipe, taught)
    assert d.verdict == "NOK" and not d.degraded and len(d.defects) == 1


def test_a_recipe_that_widens_keeps_its_widening_unless_it_gives_a_limit():
    widen = Recipe(id="r", method="cmd", masks={"edge_margin_mm": 0.6},
                   threshold={"strategy": "sigma", "k": 8, "per_pixel": True, "dilate_px": 1,
                              "noise_tolerance": 1.5}, tolerance="1/1×0.3")
    taught = _teach(widen)
    d = decide(_part(3, noise=4.0), widen, taught)
    assert d.verdict == "OK" and d.noise.widened and not d.degraded
    capped = widen.model_copy(update={"quality": QualitySpec(max_noise=3.0)})
    assert decide(_part(3, noise=4.0), capped, taught).degraded


def test_the_noise_gate_is_opt_in():
    # Without ``quality.max_noise`` a noisier part is judged as taught (the noise figure
    # reads 1.6-4x on good parts of the bench's lots at the nominal noise: a default limit
    # rejected good parts); the power gate stays on.
    recipe = _recipe()
    taught = _teach(recipe)
    d = decide(_part(1, noise=4.0), recipe, taught)
    assert not d.degraded and not (d.reason or "").startswith(DEGRADED)
    assert d.content()["acquisition_quality"]["degraded"] is False
    assert d.content()["acquisition_quality"]["noise_level"] > 2.5  # measured, reported
    assert QualitySpec().noise_limit(0.0) is None and QualitySpec().min_power == 0.8


def test_rejects_are_counted_by_cause():
    recipe = _recipe(max_noise=1.5)
    taught = _teach(recipe)
    m = Metrics.__new__(Metrics)
    m.rejects = {}
    for part in (_part(1, noise=4.0), _part(2, spot=3.0), _part(3), _part(4, noise=8.0)):
        m.count_reject(decide(part, recipe, taught))
    assert m.rejects == {"acquisition_degraded": 2, "defects": 1}


def test_beam_power_follows_the_laser_not_the_part():
    rng = np.random.default_rng(0)
    counts = rng.integers(100, 200, (20, 20, 3, 3)).astype(np.uint16)
    p = _beam_power(counts, 4095.0)["beam_power"]
    assert p == pytest.approx(np.median(counts.sum(axis=(2, 3))) / 4095.0)
    dimmer = (counts * 0.7).astype(np.uint16)
    assert _beam_power(dimmer, 4095.0)["beam_power"] / p == pytest.approx(0.7, abs=0.01)
    clipped = counts.copy()
    clipped[:17, :, 1, 1] = 4095  # most samples clipped: no figure rather than a wrong one
    assert _beam_power(clipped, 4095.0) == {}
    part = np.zeros((20, 20), bool)
    part[17:, :] = True  # but the part's own beams are unclipped: measured there
    assert _beam_power(clipped, 4095.0, part)["beam_power"] == pytest.approx(
        np.median(counts[17:].sum(axis=(2, 3))) / 4095.0)


def test_a_structured_residual_counts_as_noise_only_far_beyond_the_limit():
    from station.inspection.decide import AcquisitionNoise

    spec = QualitySpec(max_noise=1.5)
    structured = AcquisitionNoise(2.5, False, whiteness=2.0)
    assert degraded_reason(spec, 0.0, noise=structured) is None  # the part, judged
    white = AcquisitionNoise(2.5, False, whiteness=1.0)
    assert degraded_reason(spec, 0.0, noise=white).startswith(f"{DEGRADED} noise 2.50×")
    far = AcquisitionNoise(3.5, False, whiteness=2.0)
    assert degraded_reason(spec, 0.0, noise=far).startswith(DEGRADED)


async def test_the_plc_sees_a_degraded_nok_apart_from_a_defect_nok():
    from types import SimpleNamespace

    from station.events import Event
    from station.line.plc.modbus import ModbusHandshake, Status

    station = SimpleNamespace(settings=SimpleNamespace(plc=SimpleNamespace(modbus=None)))
    plc = ModbusHandshake(station, None)
    for degraded, defects in ((True, []), (False, [{"id": 1}])):
        plc.job_id = "j"
        content = {"verdict": "NOK", "defects": defects,
                   "acquisition_quality": {"degraded": degraded}}
        await plc.on_event(Event(1, "ResultReady", {"job_id": "j", "result_state": "Completed",
                                                   "verdict": "NOK"}, 0.0),
                           {"content": content})
        assert plc.flags & Status.DONE and plc.flags & Status.NOK
        assert bool(plc.flags & Status.DEGRADED) is degraded

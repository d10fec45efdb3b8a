"""Inverse light-field illumination (thesis 7.2, 7.3) through the simulated camera and LFG:
it catches a global index change that the gradient cannot see; a part shifted by 2 mm is
registered (pose image, the light field moved with it) and passes, while without
registration it is rejected as misaligned ("very sensitive to small variations of the
position")."""

from __future__ import annotations

import pytest

from station.evaluation.acquire import Acquirer, DeviceSession
from station.evaluation.runner import VariantRunner
from station.evaluation.stability import perturb_scene
from station.evaluation.suite import Variant
from station.inspection.methods import method_names
from station.inspection.recipes import RegistrationSpec

pytestmark = pytest.mark.skipif("inverse-lf" not in method_names(),
                                reason="inverse-lf method not registered")


async def test_inverse_lf_catches_ior_and_registers_a_2mm_shift(small_suite, monkeypatch):
    from station.inspection import registration

    poses: list[dict] = []
    from_method = registration.from_method

    def spy(processed, recipe, taught):
        reg = from_method(processed, recipe, taught)
        if reg is not None:
            poses.append(reg.pose_dict)
        return reg

    monkeypatch.setattr(registration, "from_method", spy)
    family = small_suite.family("lens")
    variant = Variant(label="inverse LF", method="inverse-lf")
    from station.inspection.methods import get_method

    async with DeviceSession(get_method("inverse-lf"), small_suite.noise, family.good_scene(),
                             seed=small_suite.seed) as session:
        runner = VariantRunner(small_suite, family, variant, Acquirer(small_suite.noise),
                               acquire_mode="devices", session=session)
        await runner.teach()
        good = family.good_scene()
        nominal = await runner.run_part(good.instance(5), "good", 5)
        assert nominal.verdict == "OK", nominal.reason
        ior = await runner.run_part(perturb_scene(good.instance(6), "ior_rel", 0.10), "ior", 6)
        assert ior.verdict == "NOK"
        part = perturb_scene(good.instance(7), "shift_x_mm", 2.0)
        poses.clear()
        shifted = await runner.run_part(part, "shift", 7)
        assert shifted.verdict == "OK", shifted.reason
        # the pose to a fraction of a camera pixel (not the smallest of a flat peak's
        # near-best whole pixels: a 2 mm shift was read as 1.50 mm)
        assert poses and poses[-1]["shift_mm"][0] == pytest.approx(2.0, abs=0.15), poses
        assert poses[-1]["tilt_deg"] == [0.0, 0.0]
        runner.recipe = runner.recipe.model_copy(
            update={"registration": RegistrationSpec(enabled=False)})
        unregistered = await runner.run_part(part, "shift", 7)
        assert unregistered.verdict == "NOK"
        assert "misaligned" in (unregistered.reason or "")

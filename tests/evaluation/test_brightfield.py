"""Bright field against enclosed bubbles (thesis 6.1.3.1: telecentric camera CNR 0.22 on the
"scattering inclusion"; 1.1.3: scattering defects are not revealed by bright field)."""

from __future__ import annotations

import asyncio

import pytest

from pipeline.metrics import ROSE_CNR
from station.evaluation.acquire import Acquirer, DeviceSession
from station.evaluation.runner import VariantRunner
from station.evaluation.suite import Variant
from station.inspection.methods import get_method, method_names

pytestmark = pytest.mark.skipif("brightfield" not in method_names(),
                                reason="brightfield method not registered")


@pytest.fixture(scope="module")
def outcomes(small_suite):
    return asyncio.run(_bubble_and_absorber(small_suite))


async def _bubble_and_absorber(small_suite):
    family = small_suite.family("lens")
    async with DeviceSession(get_method("brightfield"), small_suite.noise, family.good_scene(),
                             seed=small_suite.seed) as session:
        runner = VariantRunner(small_suite, family, Variant(label="bf", method="brightfield"),
                               Acquirer(small_suite.noise), acquire_mode="devices",
                               session=session)
        await runner.teach()
        bubble = await runner.run_part(family.parts[0].load(), "bubble", 0)
        absorber = await runner.run_part(family.parts[1].load(), "absorber", 0)
    return bubble, absorber


def test_brightfield_reveals_opaque_absorbers(outcomes):
    _, absorber = outcomes
    assert all(d["cnr"] >= ROSE_CNR and d["found"] for d in absorber.defects)


@pytest.mark.xfail(strict=True, reason=(
    "the simulator disagrees with thesis 6.1.3.1: under its area light the 0.4 mm air "
    "bubbles of lens-biconvex-bubble image as dark spots (CNR ~20-40), as the thesis's own "
    "6.4.2 bright-field column (CNR 9.6-35 on bubbles) does; docs/benchmarks.md"))
def test_brightfield_blind_to_enclosed_bubbles(outcomes):
    bubble, _ = outcomes
    assert all(d["cnr"] < ROSE_CNR for d in bubble.defects)

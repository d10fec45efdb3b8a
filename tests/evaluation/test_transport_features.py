"""Light-transport features against bright field on sub-pixel bubbles (thesis 6.4.2: the
feature ScatterCount "achieved CNRs for all defect sizes that were higher than those of the
conventional inspection approach"), through the simulated camera and display."""

from __future__ import annotations

import asyncio

import pytest

from station.evaluation.acquire import Acquirer, DeviceSession
from station.evaluation.runner import VariantRunner
from station.evaluation.suite import Family, PartSpec, Variant
from station.inspection.methods import get_method, method_names

pytestmark = pytest.mark.skipif(not {"ltm-count", "brightfield"} <= set(method_names()),
                                reason="ltm-count or brightfield not registered")

FAMILY = Family(name="bubbles", good="bubbles-subpixel", good_changes={"defects": []},
                teach_parts=2, lot_parts=1, parts=(PartSpec(scene="bubbles-subpixel"),))


async def _centre_cnrs(suite, method: str) -> dict[str, float | None]:
    async with DeviceSession(get_method(method), suite.noise, FAMILY.good_scene(),
                             seed=suite.seed) as session:
        runner = VariantRunner(suite, FAMILY, Variant(label=method, method=method),
                               Acquirer(suite.noise), acquire_mode="devices", session=session)
        await runner.teach()
        out = await runner.run_part(FAMILY.parts[0].load(), "bubbles-subpixel", 0)
    return {d["name"]: d["cnr"] for d in out.defects}


def test_scatter_count_beats_bright_field_on_subpixel_bubbles(small_suite):
    count = asyncio.run(_centre_cnrs(small_suite, "ltm-count"))
    bright = asyncio.run(_centre_cnrs(small_suite, "brightfield"))
    # The centre bubbles of 0.5 and 1.5 camera-pixel areas (thesis: 17.92 vs 9.62 and
    # 68.55 vs 35.00); every size where both images give a CNR.
    compared = [n for n in ("r0.5-0", "r1-0", "r1.5-0")
                if count[n] is not None and bright[n] is not None]
    assert len(compared) >= 2, (count, bright)
    for name in compared:
        assert count[name] > bright[name], (name, count[name], bright[name])

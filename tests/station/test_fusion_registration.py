"""The fusion methods register the part: a shifted part is judged where it lies.

Teach once on the shipped recipes (good parts at their taught place), then present parts
shifted after teaching; the estimated shift, the verdict and the defects found are checked.
"""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import fusion
from station.cli import default_recipe
from station.evaluation.fusion import fusion_bench
from station.runtime import run_inspection, teach_recipe
from station.settings import REPO_ROOT

pytestmark = pytest.mark.slow

PIXEL_MM = 0.45


async def _inspect_shifted(method: str, jobs, *, capture_mm: float | None = None):
    """Teach ``method``'s shipped recipe, then inspect [(scene, dx_mm, dy_mm)]."""
    recipe = default_recipe(method, REPO_ROOT / "config" / "recipes", None)
    if capture_mm is not None:
        recipe = recipe.model_copy(update={"registration": recipe.registration.model_copy(
            update={"capture_mm": capture_mm})})
    out = []
    async with fusion_bench() as (bench, ctx):
        async def progress(done, total, text):
            pass

        taught = await teach_recipe(ctx, recipe, progress)
        for scene, dx, dy in jobs:
            part = bench.resolve(scene)
            sx, sy, sz = part.pose.shift_mm
            bench.place_part(part.with_updates(pose={"shift_mm": [sx + dx, sy + dy, sz]}))
            _, _, decision, _ = await run_inspection(ctx, recipe, taught)
            out.append((decision, bench.last_render))
    return out


# The largest shift each passes (docs/benchmarks.md, the fusion stability sweep): beyond
# it the dark-field image changes by more than a translation (reflections of sources at a
# finite distance), which no registration undoes.
@pytest.mark.parametrize(("method", "shift_mm"), [("fusion-noise", 1.0), ("fusion-snr", 0.45),
                                                  ("darkfield", 0.45)])
async def test_a_shifted_good_part_passes_with_its_shift_estimated(method, shift_mm):
    jobs = [("fusion-lens-ok#4", 0.0, 0.0), ("fusion-lens-ok#4", shift_mm, 0.0)]
    res = await _inspect_shifted(method, jobs)
    for (scene, dx, dy), (decision, _) in zip(jobs, res, strict=True):
        assert decision.verdict == "OK", (scene, dx, dy, decision.reason, decision.defects)
        sx, sy = decision.pose["shift_mm"]
        assert decision.pose["rotation_deg"] == 0.0
        # within one pixel of the truth
        assert abs(sx - dx) <= PIXEL_MM and abs(sy - dy) <= PIXEL_MM, decision.pose


async def test_a_defect_on_a_shifted_part_is_still_found():
    res = await _inspect_shifted("fusion-snr", [("fusion-test-2", 0.0, 0.0),
                                                ("fusion-test-2", 1.0, 0.0)])
    (d0, _), (d1, _) = res
    assert d0.verdict == d1.verdict == "NOK"
    assert abs(d1.pose["shift_mm"][0] - 1.0) <= PIXEL_MM
    found = []
    for decision, render in res:
        labels = decision.labels
        found.append([bool((labels[np.asarray(t.mask, bool)] > 0).any()) for t in render.truth])
    assert found[1] == found[0] and sum(found[1]) >= 2, found


async def test_a_part_beyond_the_capture_range_is_nok_misplaced():
    res = await _inspect_shifted("fusion-noise", [("fusion-lens-ok#4", 2.0, 0.0)],
                                 capture_mm=1.0)
    decision, _ = res[0]
    assert decision.verdict == "NOK" and decision.reason.startswith("misplaced"), decision.reason
    assert "capture range 1 mm" in decision.reason and decision.defects == []
    assert decision.pose["shift_mm"][0] > 1.0


def test_estimate_shift_finds_a_whole_sample_shift_and_rejects_bad_input():
    rng = np.random.default_rng(3)
    ref = rng.random((40, 48)).astype(np.float32)
    cur = np.roll(np.roll(ref, 3, axis=0), -5, axis=1)
    dy, dx, match = fusion.estimate_shift(ref, cur)
    assert abs(dy - 3) < 0.25 and abs(dx + 5) < 0.25 and match > 0.99
    _, _, weak = fusion.estimate_shift(ref, rng.random((40, 48)))
    assert abs(weak) < 0.2
    with pytest.raises(ValueError, match="one shape"):
        fusion.estimate_shift(ref, ref[:-1])
    with pytest.raises(ValueError):
        fusion.estimate_shift(ref, np.full_like(ref, np.nan))

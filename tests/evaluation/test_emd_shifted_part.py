"""Issue 16: the EMD gradient on the full suite's 4 mm-shifted 96×96 lens part returns."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from pipeline.gradient import deflection_gradient
from station.evaluation.acquire import Acquirer
from station.evaluation.runner import VariantRunner
from station.evaluation.stability import perturb_noise, perturb_scene
from station.evaluation.suite import load_suite


@pytest.mark.slow
def test_emd_gradient_on_the_4mm_shifted_full_suite_part_returns():
    suite = load_suite("full")
    family = next(f for f in suite.families if f.name == "lens")
    variant = next(v for v in suite.variants if v.label == "EMD")
    sweep = next(s for s in suite.sweeps if s.parameter == "shift_x_mm")
    value = max(sweep.values)
    assert value == 4.0 and tuple(suite.scanner["spatial"]) == (96, 96)
    runner = VariantRunner(suite, family, variant, Acquirer(suite.noise))
    scene = perturb_scene(sweep.part.load(), sweep.parameter, value)
    noise = perturb_noise(suite.noise, sweep.parameter, value)
    # exactly the draw of the stability sweep's defective part at this value
    acq, _ = asyncio.run(runner.acquire(scene, f"sweep-part-{sweep.parameter}", 0, noise,
                                        sweep.part.scanner))
    counts = acq.data["deflection_map"]
    assert counts.shape[:2] == (96, 96)
    t0 = time.perf_counter()
    score = deflection_gradient(counts, distance="emd")
    assert time.perf_counter() - t0 < 120  # ~2 s here; it used to never return
    assert np.isfinite(score).all() and score.max() > 0

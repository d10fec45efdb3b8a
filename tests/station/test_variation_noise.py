"""The registered variation model when the acquisition is noisier than at teach time
(issue 11): a laser ageing or a detector degrading raises and scatters every good part's
score, and a per-pixel σ taught on a few parts at the nominal noise would call all of it
defects. The station measures the part's acquisition noise against the teach's (the
high-pass σ of its residual), widens the model by the residual's own offset and spread
and says so in the result."""

from __future__ import annotations

import numpy as np
import pytest

from station.inspection.decide import acquisition_noise, decide
from station.inspection.methods import Processed
from station.inspection.recipes import Recipe
from station.inspection.registration import TeachLot

N = 64
PITCH = 0.5
AXIS = (np.arange(N) - (N - 1) / 2) * PITCH
YY, XX = np.meshgrid(AXIS, AXIS, indexing="ij")
R = np.hypot(XX, YY)
DISC = R < 12.0
SIGMA_NOISE = 0.05


def _recipe(**threshold) -> Recipe:
    """A sigma recipe with the noise-aware widening on (an opt-in, see the last test)."""
    threshold = {"noise_tolerance": 1.5, **threshold}
    return Recipe(id="r", method="cmd", masks={"edge_margin_mm": 0.6},
                  threshold={"strategy": "sigma", "k": 8, "per_pixel": True, "dilate_px": 1,
                             **threshold},
                  tolerance="1/1×0.3")


def _part(seed: int, noise: float = 1.0, spot: float = 0.0, bulge: float = 0.0,
          rings: float = 1.3, amplitude: float = 0.4) -> Processed:
    """A lens-like part: the score's structure (rings and a bright outline), the lot's own
    variation (a ring's amplitude), and acquisition noise ``noise`` × the nominal — a
    distance score's noise both scatters and raises it (its mean grows with σ²).
    ``spot``: a 2×2 local defect of that height; ``bulge``: a smooth, wide deviation of
    the part (a shape defect) of that height; ``rings``: the ring pattern's spatial
    frequency (another refractive index moves every ring), ``amplitude`` their height."""
    rng = np.random.default_rng(seed)
    lot = 1.0 + 0.02 * rng.normal()
    score = 1.0 + amplitude * lot * np.cos(R * rings) ** 2
    edge = DISC & (R > 11.2)
    score[edge] += 3.0
    s = SIGMA_NOISE * noise
    score = score + rng.normal(0, s, (N, N)) + 4.0 * s * s
    if spot:
        score[20:22, 36:38] += spot
    if bulge:
        score += bulge * np.exp(-((XX - 3) ** 2 + YY**2) / (2 * 4.0**2))
    score[~DISC] = 0.0
    return Processed(score.astype(np.float32), AXIS.copy(), AXIS.copy(), DISC.copy())


def _teach(recipe: Recipe, n: int = 4, **part) -> dict[str, np.ndarray]:
    lot = TeachLot(recipe)
    for k in range(n):
        lot.add(_part(100 + k, **part))
    return lot.taught()


def test_the_teach_lot_stores_its_noise_level():
    taught = _teach(_recipe())
    # The residual's high-pass σ of the nominal noise (σ 0.05 per sample, independent)
    assert float(taught["score_noise"]) == pytest.approx(SIGMA_NOISE, rel=0.15)


def test_nominal_noise_is_judged_as_taught():
    recipe = _recipe()
    taught = _teach(recipe)
    for k in range(6):
        d = decide(_part(k), recipe, taught)
        assert d.verdict == "OK", d.defects
        assert d.noise is not None and not d.noise.widened
        assert 0.7 < d.noise.level < 1.3
        assert d.content()["acquisition_noise"]["warning"] is None
    # unchanged from the model without the noise estimate
    off = _recipe(noise_tolerance=0)
    part = _part(3, spot=1.0)
    a, b = decide(part, recipe, taught), decide(part, off, taught)
    assert a.defects == b.defects and a.threshold == b.threshold


@pytest.mark.parametrize("noise", [4.0, 8.0])
def test_good_parts_of_a_noisier_acquisition_are_not_rejected(noise):
    recipe = _recipe()
    taught = _teach(recipe)
    off = _recipe(noise_tolerance=0)
    for k in range(4):
        part = _part(k, noise=noise)
        # the taught model alone calls the noise defects
        assert decide(part, off, taught).verdict == "NOK"
        d = decide(part, recipe, taught)
        assert d.verdict == "OK", (d.reason, d.noise)
        assert d.noise.widened and d.noise.level == pytest.approx(noise, rel=0.25)
        warning = d.content()["acquisition_noise"]["warning"]
        assert warning.startswith(f"acquisition noise {d.noise.level:.1f}× the taught level")


def test_a_defect_above_the_noise_is_still_found_when_noisier():
    recipe = _recipe()
    taught = _teach(recipe)
    d = decide(_part(7, noise=4.0, spot=3.0), recipe, taught)
    assert d.noise.widened
    assert d.verdict == "NOK" and len(d.defects) == 1, d.defects
    cx, cy = d.defects[0]["center_mm"]
    assert abs(cx - AXIS[36]) < 1.0 and abs(cy - AXIS[20]) < 1.0


def test_a_smooth_deviation_of_the_part_is_not_taken_for_noise():
    # A shape defect changes the score over a wide area: the high-pass noise estimate
    # cancels it, so the model is not widened and the deviation is found.
    recipe = _recipe()
    taught = _teach(recipe)
    d = decide(_part(8, bulge=1.5), recipe, taught)
    assert d.noise is not None and not d.noise.widened and d.noise.level < 1.3
    assert d.verdict == "NOK" and d.defects


def test_a_part_changed_as_a_whole_is_not_taken_for_noise():
    # Another refractive index moves every ring: the residual is large everywhere, its
    # high-pass σ far above the taught noise — but spatially structured, not white.
    recipe = _recipe()
    taught = _teach(recipe, amplitude=2.0)
    part = _part(9, rings=1.5, amplitude=2.0)
    d = decide(part, recipe, taught)
    assert d.verdict == "NOK"  # defects, or "wrong part type" by its structure
    noise = acquisition_noise(part.score, d.mask, recipe.threshold, taught)
    assert noise is not None and noise.level > 3
    assert not noise.widened and noise.whiteness > 1.4
    # the same part with white noise of that level is widened
    noisy = decide(_part(9, noise=4.0, amplitude=2.0), recipe, taught)
    assert noisy.verdict == "OK" and noisy.noise.widened and noisy.noise.whiteness < 1.2


def test_no_noise_estimate_without_a_taught_level_or_for_other_strategies():
    recipe = _recipe()
    taught = _teach(recipe)
    part = _part(1, noise=4.0)
    old = {k: v for k, v in taught.items() if k != "score_noise"}  # taught before the change
    d = decide(part, recipe, old)
    assert d.noise is None and d.content()["acquisition_noise"] is None
    mad = Recipe(id="r", method="cmd", threshold={"strategy": "mad", "k": 8}, tolerance="1/1×0.3")
    assert acquisition_noise(part.score, part.mask, mad.threshold, taught) is None


def test_the_widening_is_an_opt_in_the_level_is_always_reported():
    # The shipped default keeps the model as taught: the noise estimate also reads a
    # registration residual as noise (measured: a gob 4 mm off, level 7.6, widened 15x,
    # its defects unfound), and an unfound defect is worse than a rejected good part.
    default = Recipe(id="r", method="cmd", masks={"edge_margin_mm": 0.6},
                     threshold={"strategy": "sigma", "k": 8, "per_pixel": True},
                     tolerance="1/1×0.3")
    assert default.threshold.noise_tolerance == 0
    taught = _teach(default)
    d = decide(_part(1, noise=4.0), default, taught)
    assert d.verdict == "NOK"  # noisier than taught: rejected, as the model was taught
    noise = d.content()["acquisition_noise"]
    assert noise["widened"] is False and noise["warning"] is None
    assert noise["level"] == pytest.approx(4.0, rel=0.25)  # but the level is in the result

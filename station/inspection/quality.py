"""The acquisition quality gate: a measurement too degraded to judge is not judged.

A laser ageing or a detector degrading raises and scatters every good part's score; a
variation model taught at the nominal noise calls that scatter defects ("defect #11 has
grade 1.58 mm") and the line cannot tell "this part is bad" from "this measurement is
bad". Beyond the recipe's limits the decide step therefore ends the part with a distinct
outcome: ``NOK`` with a reason that begins :data:`DEGRADED` and names the measured figure,
no defect list, and the station raises a condition and counts it apart
(:mod:`station.runtime.stages`).

Two figures, both measured on the part's own acquisition against the teach lot's:

* **noise**: the high-pass σ of the part's residual from the taught mean over the taught
  one (:func:`station.inspection.decide.acquisition_noise`, ``level``), counted up to
  twice the limit only where the residual is white (a part changed as a whole leaves a
  structured residual: judged as taught, since that is the part, not the acquisition),
  beyond twice the limit whatever its structure;
* **power**: the free-field beam power (the median over the samples outside the part of
  each beam's summed counts, as a fraction of full scale; the scanner methods measure it,
  :attr:`~station.inspection.methods.base.Processed.quality`) over the teach lot's median.

Design choice — zero false accepts first: the gate can only turn a verdict into NOK,
never a NOK into OK, so a degraded measurement never passes a defective part. Below the
limits the part is judged exactly as taught.

Design choice — no false rejects from the gate itself: the power gate is on by default
(the free-field beam power of a good part is the teach lot's within a few per cent); the
noise gate applies only where a recipe states ``quality.max_noise``. The noise figure is
measured on the part's residual from the taught mean, and on the quick bench's lots at
the *nominal* noise it reads 1.6–4× on good parts of the lens, gob and headlamp (placement
residuals and each part's own structure, not noise): a default limit of 1.5× rejected
12–50 % of the good parts of every ``sigma`` recipe there. A recipe whose lot is steady
(teach at the line's placement scatter, then read ``acquisition_noise.level`` of good
parts in the results) sets its limit above that. The old opt-in widening
(``threshold.noise_tolerance``) keeps its meaning: a recipe that turns it on judges noisy
parts with the widened model, and its noise gate applies only where ``max_noise`` is
given explicitly.
"""

from __future__ import annotations

import math
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["DEFAULT_MAX_NOISE", "DEGRADED", "QualitySpec", "degraded_reason"]

#: Every degraded outcome's reason begins with this (the line's contract).
DEGRADED = "acquisition degraded:"
#: A suggested noise limit (× the taught level) for a recipe whose good parts read below
#: it (not applied unless the recipe states ``quality.max_noise``; see the module notes).
DEFAULT_MAX_NOISE = 1.5


class QualitySpec(BaseModel):
    """Recipe ``quality``: the limits beyond which an acquisition is not judged.

    ``max_noise``: the part's acquisition noise over the taught level (none by default:
    the noise gate is opt-in, see the module notes); ``min_power``: the free-field beam
    power over the taught one (a laser below 80 % of its taught power; on by default);
    ``enabled: false`` turns the gate off."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    enabled: bool = True
    max_noise: float | None = Field(None, gt=1, le=100, allow_inf_nan=False)
    min_power: float = Field(0.8, gt=0, lt=1, allow_inf_nan=False)

    def noise_limit(self, noise_tolerance: float) -> float | None:
        """The effective noise limit: the recipe's ``max_noise`` (None: no noise gate).
        ``noise_tolerance`` (a recipe that widens its model) changes nothing here: such a
        recipe's gate, too, applies only where ``max_noise`` is given."""
        if not self.enabled:
            return None
        return self.max_noise


def degraded_reason(spec: QualitySpec, noise_tolerance: float, *, noise: Any = None,
                    power: float | None = None, taught_power: float | None = None,
                    white_ratio: float = 1.4) -> str | None:
    """The degraded outcome's reason, or None when the acquisition may be judged.

    Parameters
    ----------
    spec : QualitySpec
    noise_tolerance : float
        The recipe's ``threshold.noise_tolerance`` (see :meth:`QualitySpec.noise_limit`).
    noise : AcquisitionNoise, optional
        The part's measured noise (``level``, ``whiteness``).
    power, taught_power : float, optional
        The part's and the teach lot's free-field beam power (fractions of full scale).
    white_ratio : float
        A residual whose ``whiteness`` exceeds this is structure, not noise.
    """
    if not spec.enabled:
        return None
    if power is not None and taught_power is not None and taught_power > 0 \
            and math.isfinite(power):
        ratio = power / taught_power
        if ratio < spec.min_power:
            return (f"{DEGRADED} laser power {100 * ratio:.0f} % of the taught "
                    f"(limit {100 * spec.min_power:.0f} %): check the light source, or "
                    "prepare the recipe again")
    limit = spec.noise_limit(noise_tolerance)
    # Between the limit and twice it, only a white residual counts (a lot's own structure
    # reads up to ~2× on a steep lens: measured 0.6–1.9 at the nominal noise); beyond
    # twice the limit the level alone decides — a part changed that much is NOK anyway.
    if noise is not None and limit is not None and math.isfinite(noise.level) \
            and noise.level > limit and (noise.whiteness <= white_ratio
                                         or noise.level > 2.0 * limit):
        return (f"{DEGRADED} noise {noise.level:.2f}× the taught level (limit {limit:g}×): "
                "check the light source and the detector, or prepare the recipe again")
    return None

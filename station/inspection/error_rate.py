"""A taught threshold with a stated error rate: per-part false-reject rate ↔ per-sample limit.

A taught per-sample limit ``mean + k·σ`` with ``mean`` and ``σ`` from ``n`` good parts is
not a z-score: a new good part's value ``x`` at one sample satisfies
``(x − mean) / (s·√(1 + 1/n)) ~ t(n − 1)`` (a prediction interval, Student t with
``n − 1`` degrees of freedom), and a part is rejected when any of its ``m`` judged samples
exceeds its limit. This module turns one into the other, in both directions:

* a recipe that states ``threshold.false_reject_rate`` α (per part) gets the per-sample
  tail ``p = 1 − (1 − α)^(1/m)`` (Šidák) and the multiplier
  ``q = t⁻¹(1 − p; n − 1)·√(1 + 1/n)`` (:func:`multiplier_for_rate`);
* a recipe that gives ``k`` is told its expected rate
  ``1 − (1 − P(T > k/√(1 + 1/n)))^m`` (:func:`rate_for_multiplier`);
* and either is told the number of good parts it needs (:func:`min_teach_parts`).

Assumptions, each chosen to err towards *fewer* false rejects than stated (the measured
rate should lie at or below the expected one):

* **Spatial correlation.** Neighbouring samples are correlated (a gradient compares each
  sample with its neighbours, the beam overlaps them). Šidák over all ``m`` judged
  samples is exact for independent samples and conservative for positively correlated
  ones; the decide step's 3×3 dilation of the limit and ``min_area_px`` ≥ 2 only lower the
  rate further. The expected rate is therefore an upper bound.
* **Degrees of freedom.** The pooled variation image (:func:`pooled_sigma`) is a robust
  estimate, but its neighbours' spreads are taken as fully correlated, so it is credited
  with the ``n − 1`` degrees of freedom of one sample, not ``(n − 1)·w²``.
* **Normality.** The residual of a good part is taken as Gaussian; heavy tails would make
  the t quantile optimistic — which is why the measured rate is reported beside it
  (``station bench rates``).

Pooling (HALCON's variation model thresholds ``max(a, b·v)`` with an absolute part ``a``
and a relative part ``b·v``): each sample's σ is ``max(s_i, √mean_{w×w}(s²), a)`` — never
below its own taught spread (a one-sample ring keeps its own σ), never below its
neighbourhood's RMS spread (one lucky-small σ from 8 values is no trap), never below
``a``. What is general is the relative part (the multiplier derived from the rate) and an
absolute part that is itself relative to the *typical* taught σ (``sigma_floor_factor`` ×
the median σ of the judged samples): an absolute part in score units would depend on the
method, the rig and the ADC, so it stays an explicit recipe value (``sigma_floor``, default
0) rather than a default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from scipy import stats

__all__ = ["DEFAULT_TARGET_RATE", "MAX_TEACH_PARTS", "TeachReport", "min_teach_parts",
           "multiplier_for_rate", "per_sample_tail", "pooled_sigma", "rate_for_multiplier",
           "summary", "teach_report"]

#: The per-part false-reject rate a ``k`` recipe's ``min_teach_parts`` is measured against
#: (one good part in a thousand), where the recipe states none.
DEFAULT_TARGET_RATE = 1e-3
#: The largest lot :func:`min_teach_parts` searches (the recipe's ``teach.n_parts`` bound).
MAX_TEACH_PARTS = 1000


def _check(n: int, samples: int) -> None:
    if int(n) < 2:
        raise ValueError(f"a taught σ needs at least 2 good parts, got n={n}")
    if int(samples) < 1:
        raise ValueError(f"samples judged per part must be >= 1, got {samples}")


def per_sample_tail(rate: float, samples: int) -> float:
    """The per-sample tail ``p`` with ``1 − (1 − p)^m = rate`` (Šidák).

    Parameters
    ----------
    rate : float
        Per-part false-reject rate, in (0, 1).
    samples : int
        Judged samples per part, ``m`` ≥ 1.

    Returns
    -------
    float

    Examples
    --------
    >>> round(per_sample_tail(0.001, 1000) * 1e6, 3)
    1.0
    """
    if not (0.0 < rate < 1.0 and math.isfinite(rate)):
        raise ValueError(f"false-reject rate must be in (0, 1), got {rate!r}")
    _check(2, samples)
    return -math.expm1(math.log1p(-rate) / int(samples))


def multiplier_for_rate(rate: float, n: int, samples: int) -> float:
    """The per-sample multiplier ``q`` of σ for a per-part rate ``rate``.

    ``q = t⁻¹(1 − p; n − 1)·√(1 + 1/n)`` with ``p`` from :func:`per_sample_tail`.

    Parameters
    ----------
    rate : float
        Per-part false-reject rate, in (0, 1).
    n : int
        Good parts the σ was taught on, ≥ 2.
    samples : int
        Judged samples per part.

    Returns
    -------
    float

    Examples
    --------
    >>> round(multiplier_for_rate(0.001, 1000, 10_000), 2)  # ≈ the normal z of 1e-7
    5.2
    """
    _check(n, samples)
    p = per_sample_tail(rate, samples)
    return float(stats.t.isf(p, int(n) - 1)) * math.sqrt(1.0 + 1.0 / int(n))


def rate_for_multiplier(k: float, n: int, samples: int) -> float:
    """The expected per-part false-reject rate of a per-sample limit ``mean + k·σ``.

    Parameters
    ----------
    k : float
        Multiplier of the taught σ, > 0.
    n, samples : int
        As in :func:`multiplier_for_rate`.

    Returns
    -------
    float
        In [0, 1]; an upper bound under the module's assumptions.
    """
    _check(n, samples)
    if not (k > 0 and math.isfinite(k)):
        raise ValueError(f"k must be a finite number > 0, got {k!r}")
    p = float(stats.t.sf(k / math.sqrt(1.0 + 1.0 / int(n)), int(n) - 1))
    return float(-np.expm1(int(samples) * np.log1p(-p))) if p < 1 else 1.0


def min_teach_parts(samples: int, *, rate: float | None = None, k: float | None = None,
                    max_k: float | None = None) -> int | None:
    """The smallest lot that meets a target, or None when no lot up to
    :data:`MAX_TEACH_PARTS` does.

    Two questions, one answer each:

    * ``rate`` and ``max_k`` (a rate recipe): the smallest ``n`` whose multiplier
      :func:`multiplier_for_rate` is at most ``max_k`` (the coarsest limit the recipe
      accepts — a smaller lot meets the rate only by losing sensitivity);
    * ``k`` and ``rate`` (a ``k`` recipe): the smallest ``n`` at which
      :func:`rate_for_multiplier` is at most ``rate``.

    Both are monotone in ``n``, so a bisection finds them.
    """
    if rate is None or (k is None) == (max_k is None):
        raise ValueError("give rate and exactly one of k or max_k")

    def ok(n: int) -> bool:
        if max_k is not None:
            return multiplier_for_rate(rate, n, samples) <= max_k
        assert k is not None
        return rate_for_multiplier(k, n, samples) <= rate

    lo, hi = 2, MAX_TEACH_PARTS
    if not ok(hi):
        return None
    while lo < hi:
        mid = (lo + hi) // 2
        if ok(mid):
            hi = mid
        else:
            lo = mid + 1
    return lo


def pooled_sigma(std: np.ndarray, mask: np.ndarray, radius_px: int) -> np.ndarray:
    """Each sample's σ pooled with its neighbourhood's: ``max(s_i, √mean_w(s²))``.

    Parameters
    ----------
    std : ndarray of shape (H, W)
        The taught per-sample σ.
    mask : ndarray of bool, shape (H, W)
        Samples whose σ may be pooled (the judged ones): others neither give nor take.
    radius_px : int
        The window is ``(2·radius_px + 1)²``; 0 returns ``std`` unchanged.

    Returns
    -------
    ndarray of shape (H, W), float32
        ≥ ``std`` everywhere; equal to it outside ``mask``.
    """
    s = np.asarray(std, np.float32)
    if s.ndim != 2 or np.shape(mask) != s.shape:
        raise ValueError(f"std must be (H, W) and mask the same shape, got {s.shape} and "
                         f"{np.shape(mask)}")
    if not 0 <= int(radius_px) <= 10:
        raise ValueError(f"pool radius must be in [0, 10] samples, got {radius_px}")
    if radius_px == 0:
        return s.copy()
    sel = np.asarray(mask, bool)
    size = (2 * int(radius_px) + 1,) * 2
    w = sel.astype(np.float32)
    var_sum = cv2.boxFilter(np.where(sel, s * s, 0).astype(np.float32), -1, size,
                            normalize=False, borderType=cv2.BORDER_CONSTANT)
    count = cv2.boxFilter(w, -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT)
    pooled = np.sqrt(var_sum / np.maximum(count, 1.0))
    return np.where(sel, np.maximum(s, pooled), s).astype(np.float32)


@dataclass(frozen=True)
class TeachReport:
    """What a taught lot promises: see :func:`teach_report`."""

    n: int
    samples: int
    multiplier: float
    expected_false_reject_rate: float
    min_teach_parts: int | None
    target_rate: float

    def content(self) -> dict[str, Any]:
        return {"n_parts": self.n, "samples_judged": self.samples,
                "multiplier": round(self.multiplier, 4),
                "expected_false_reject_rate": float(f"{self.expected_false_reject_rate:.4g}"),
                "expected_false_rejects_per_1000": round(
                    1000.0 * self.expected_false_reject_rate, 3),
                "min_teach_parts": self.min_teach_parts, "target_rate": self.target_rate}

    def arrays(self) -> dict[str, np.ndarray]:
        """The report as taught arrays (stored with the recipe's taught ``.npz``)."""
        return {"frr_n": np.asarray(self.n), "frr_samples": np.asarray(self.samples),
                "frr_multiplier": np.asarray(self.multiplier),
                "frr_expected": np.asarray(self.expected_false_reject_rate),
                "frr_min_parts": np.asarray(-1 if self.min_teach_parts is None
                                            else self.min_teach_parts),
                "frr_target": np.asarray(self.target_rate)}

    @classmethod
    def from_taught(cls, taught: dict[str, Any]) -> TeachReport | None:
        if "frr_expected" not in taught:
            return None
        mp = int(np.asarray(taught["frr_min_parts"]))
        return cls(int(np.asarray(taught["frr_n"])), int(np.asarray(taught["frr_samples"])),
                   float(np.asarray(taught["frr_multiplier"])),
                   float(np.asarray(taught["frr_expected"])), None if mp < 0 else mp,
                   float(np.asarray(taught["frr_target"])))


def teach_report(spec: Any, n: int, samples: int, modes: int = 0) -> TeachReport:
    """The expected false-reject rate and the lot size needed, for a ``sigma`` threshold.

    Parameters
    ----------
    spec : ThresholdSpec
        ``false_reject_rate`` and ``max_k`` (a rate recipe) or ``k``.
    n : int
        Good parts taught.
    samples : int
        Judged samples per part (the teach lot's typical count).
    modes : int
        Placement modes taught (:mod:`station.inspection.modes`): each costs the σ a degree
        of freedom, so the t quantile is that of ``n − modes`` parts (the lot needed is
        the one without modes: a lot with no degree of freedom to spare teaches fewer, see
        :class:`station.inspection.teaching.TeachLot`).
    """
    rate = getattr(spec, "false_reject_rate", None)
    eff = max(int(n) - int(modes), 2)
    if rate is not None:
        q = multiplier_for_rate(rate, eff, samples)
        need = min_teach_parts(samples, rate=rate, max_k=spec.max_k)
        return TeachReport(n, samples, q, rate_for_multiplier(q, eff, samples), need, rate)
    k = float(spec.k)
    need = min_teach_parts(samples, rate=DEFAULT_TARGET_RATE, k=k)
    return TeachReport(n, samples, k, rate_for_multiplier(k, eff, samples), need,
                       DEFAULT_TARGET_RATE)


def summary(taught: dict[str, Any] | None) -> dict[str, Any]:
    """The REST recipe summary's keys: ``expected_false_reject_rate``, ``min_teach_parts``
    and ``false_reject`` (the whole report); None each without a taught report."""
    report = None
    if taught is not None:
        try:
            report = TeachReport.from_taught(taught)
        except (KeyError, TypeError, ValueError):  # an older or foreign file: no report
            report = None
    c = report.content() if report is not None else None
    return {"expected_false_reject_rate": c["expected_false_reject_rate"] if c else None,
            "min_teach_parts": c["min_teach_parts"] if c else None, "false_reject": c}

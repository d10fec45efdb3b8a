"""Placement modes of the variation model: what placement does to a good part's score, taught
from the lot and fitted to every part before it is judged.

A part placed on the line is shifted, rotated, tilted and moved along the axis within the
feeder's scatter. Registration undoes the in-plane part of it (:mod:`station.inspection.
registration`), but a tilt out of the plane or an axial shift changes the part's own
deflection pattern — a lens seen 5° off its axis bends every beam a little differently —
and the residual of a sub-sample misregistration is structured too. In a lot taught
across the line's placements all of this enters each sample's σ, and on steep structure
(a lens's zone 5–8 mm from its centre) it swamps a 0.1 mm defect.

The lot itself says what placement does: the registered scores of ``n`` good parts minus
their mean span a few smooth *modes* that carry most of the lot's variance (the placement
degrees of freedom: two tilts, an axial shift, the sub-sample remainders), above a floor of
``n − 1`` roughly equal noise directions. This module

* **teaches** the modes (:func:`teach_modes`): the singular vectors of the lot's residual
  matrix over the samples every part was judged on whose variance exceeds
  :data:`MODE_FACTOR` × the median (the noise floor), at most :data:`MAX_MODES` and at most
  ``(n − 1) // 3`` of them (each mode costs a degree of freedom of every sample's σ: the t
  quantile of :mod:`station.inspection.error_rate` is taken for ``n − m`` parts); each
  sample's σ is then taught on the *held-out* residual — every part fitted, as an
  inspected part is, by the modes and mean of the other parts — since the residual of a
  part after modes fitted to it too is smaller than a new part's;
* **fits** them to each inspected part (:func:`fit_modes`): the part's residual from the
  taught mean, over its judged samples, is fitted by the modes with iteratively reweighted
  least squares (Tukey's biweight in units of the taught σ: a defect's samples lie many σ
  out and are weighted to zero — a local defect cannot be absorbed by a mode that spans
  the whole part), and the taught mean is moved by the fit;
* **bounds** the fit to the taught placements: each coefficient is clipped to
  :data:`EXTRAPOLATION` × the largest the lot showed, so a part unlike every good part (the
  wrong power, a global shape error) keeps its residual and is judged on it.

This is a linear model of mean and σ in the measured pose, with the pose coordinates
measured from the score itself — the general choice: a tilt shows as a smooth change of
the score on every family (lens, gob, headlamp), whereas its physical angle cannot be told
from one scan's mean deflection (a tilted lens's prism is the signature of a decentration;
measured in ``docs/error-rates.md``). Nothing here is tuned to a scene: the number of
modes is the lot's own.

Opt-in (``threshold.placement_modes``, default 0), measured: on a lens taught across the
line's placement it removes false rejects and finds more small defects at the same stated
rate; on a part whose good parts *flicker* (the gob's bin-crossing line that some parts
show and others not) the modes follow the flicker in the lot and a robust fit cannot in a
new part, and false rejects rise (0 → 21 of 100) — ``station bench rates`` tells which.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["EXTRAPOLATION", "MAX_MODES", "MODE_FACTOR", "TUKEY_CUTOFF", "apply_modes",
           "fit_modes", "mode_count", "mode_keys", "teach_modes"]

#: A mode's variance over the lot must exceed this multiple of the median of the lot's
#: residual variances (the noise floor of ``n − 1`` directions) to be kept.
MODE_FACTOR = 3.0
#: At most this many modes (two sub-sample remainders, two tilts, an axial shift, the
#: astigmatism a tilt adds).
MAX_MODES = 6
#: A part's fitted coefficient may exceed the lot's largest by this factor at most.
EXTRAPOLATION = 1.5
#: Tukey biweight cut-off of the robust fit, in taught σ.
TUKEY_CUTOFF = 4.685


def mode_keys(taught: dict[str, Any]) -> list[str]:
    """The taught mode images' keys (``score_mode_0`` …), in order."""
    return sorted((k for k in taught if k.startswith("score_mode_") and k[11:].isdigit()),
                  key=lambda k: int(k[11:]))


def mode_count(taught: dict[str, Any]) -> int:
    """How many placement modes ``taught`` holds (0 without)."""
    return len(mode_keys(taught))


def teach_modes(scores: list[np.ndarray], judged: list[np.ndarray], mean: np.ndarray,
                std: np.ndarray, *, max_modes: int | None = None) -> dict[str, np.ndarray]:
    """The placement modes of a registered teach lot.

    Parameters
    ----------
    scores : list of ndarray of shape (H, W)
        Each good part's score in the reference frame (n ≥ 2 of them).
    judged : list of ndarray of bool, shape (H, W)
        Where each part was judged, in the reference frame.
    mean, std : ndarray of shape (H, W)
        The lot's per-sample mean and σ (``n − 1`` degrees of freedom).
    max_modes : int, optional
        At most this many modes (default :data:`MAX_MODES`; 0 teaches none).

    Returns
    -------
    dict
        Empty when no mode stands out of the noise floor (or the lot is too small);
        otherwise ``score_mode_<i>`` (H, W) float32 unit-norm images (zero outside the
        common support), ``score_mode_lot`` (n, m) the lot's coefficients,
        ``score_mode_support`` (H, W) uint8 and ``score_std`` (H, W) float32, the σ after
        the modes with ``n − 1 − m`` degrees of freedom (as taught outside the support).
    """
    n = len(scores)
    limit = MAX_MODES if max_modes is None else int(max_modes)
    limit = min(limit, (n - 1) // 3)
    if n < 5 or limit < 1:
        return {}
    support = np.logical_and.reduce([np.asarray(j, bool) for j in judged])
    p = int(np.count_nonzero(support))
    if p < 4 * n:
        return {}
    mu = np.asarray(mean, np.float64)[support]
    x = np.stack([np.asarray(s, np.float64)[support] - mu for s in scores])  # (n, p)
    u, sv, vt = np.linalg.svd(x, full_matrices=False)
    var = sv[: n - 1] ** 2  # the residuals sum to zero: n − 1 directions at most
    floor = float(np.median(var))
    if not floor > 0:
        return {}
    m = int(np.count_nonzero(var[:limit] > MODE_FACTOR * floor))
    # keep only the leading run of strong modes (a weak one between strong ones is noise)
    for i in range(m):
        if var[i] <= MODE_FACTOR * floor:
            m = i
            break
    if m < 1:
        return {}
    coef = u[:, :m] * sv[:m]  # (n, m)
    sd, worst = _held_out_sigma(x, m)
    out: dict[str, np.ndarray] = {}
    for i in range(m):
        img = np.zeros(support.shape, np.float32)
        img[support] = vt[i]
        out[f"score_mode_{i}"] = img
    new_std = np.asarray(std, np.float32).copy()
    new_std[support] = sd.astype(np.float32)
    held_max = np.zeros(support.shape, np.float32)
    held_max[support] = worst.astype(np.float32)
    out.update(score_mode_lot=coef.astype(np.float64), score_std=new_std,
               score_held_out_max=held_max)
    return out


def _held_out_sigma(x: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Each sample's σ of a *new* part's residual after ``m`` modes: every part held out in
    turn, the mean and modes taught on the others, the part's residual after its fit;
    and the largest of those residuals (both of shape (p,)).

    The in-sample residual after ``m`` modes fitted to the same parts is smaller than a new
    part's (the modes follow each part's own noise a little); held out, the σ is the one an
    inspected part meets — the model's own uncertainty included.
    """
    n = x.shape[0]
    held = []
    for i in range(n):
        others = np.delete(x, i, axis=0)
        centre = others.mean(axis=0)
        vt = np.linalg.svd(others - centre, full_matrices=False)[2][:m]
        held.append((x[i] - centre, vt, (others - centre) @ vt.T))
    # First the least-squares residuals (the modes are orthonormal), then each part fitted
    # as an inspected part is (fit_modes: robust, bounded, weighted by that σ) — a sample
    # where the lot's parts differ in a way the robust fit does not follow (a bin-crossing
    # line that some good parts show and others not) keeps its spread.
    sd = np.sqrt(np.mean([(r - vt.T @ (vt @ r)) ** 2 for r, vt, _ in held], axis=0))
    acc, worst = np.zeros(x.shape[1]), np.zeros(x.shape[1])
    for r, vt, lot in held:
        c = fit_modes(r, sd, vt, lot)
        e = r - c @ vt
        acc += e * e
        np.maximum(worst, e, out=worst)
    return np.sqrt(acc / n), worst


def fit_modes(residual: np.ndarray, sigma: np.ndarray, modes: np.ndarray,
              lot: np.ndarray, *, max_iter: int = 10) -> np.ndarray:
    """Robust coefficients of the modes for one part's residual.

    Parameters
    ----------
    residual : ndarray of shape (P,)
        The part's score minus the taught mean over its judged samples.
    sigma : ndarray of shape (P,)
        The taught σ there (floored at its median for the weights).
    modes : ndarray of shape (m, P)
        The mode images there.
    lot : ndarray of shape (n, m)
        The teach lot's coefficients (the bound of the fit).
    max_iter : int
        Reweighting rounds at most.

    Returns
    -------
    ndarray of shape (m,)
        Each within ±:data:`EXTRAPOLATION` × the lot's largest magnitude of that mode.
    """
    r = np.asarray(residual, np.float64)
    s = np.asarray(sigma, np.float64)
    # Each sample weighs by 1/σ², σ floored at the typical (median) σ: a σ taught on n
    # values is lucky-small here and there, and those few samples would otherwise decide
    # the whole fit (the modes themselves were taught unweighted).
    s = np.maximum(s, max(float(np.median(s)) if s.size else 0.0, 1e-12))
    a = np.asarray(modes, np.float64).T / s[:, None]  # (P, m), whitened
    b = r / s
    bound = EXTRAPOLATION * np.max(np.abs(np.asarray(lot, np.float64)), axis=0)
    w = np.ones_like(b)
    c: np.ndarray = np.zeros(a.shape[1])
    for _ in range(max_iter):
        sw = np.sqrt(w)
        c = np.linalg.lstsq(a * sw[:, None], b * sw, rcond=None)[0]
        c = np.clip(c, -bound, bound)
        z = np.clip(np.abs(b - a @ c) / TUKEY_CUTOFF, 0.0, 1.0)
        new = (1.0 - z * z) ** 2
        if np.max(np.abs(new - w)) < 1e-3:
            break
        w = new
    return c


def apply_modes(score: np.ndarray, mask: np.ndarray, taught: dict[str, Any],
                ) -> tuple[dict[str, Any], np.ndarray | None]:
    """``taught`` with its mean moved by the part's fitted modes (see the module).

    Parameters
    ----------
    score : ndarray of shape (H, W)
    mask : ndarray of bool, shape (H, W)
        The part's judged samples.
    taught : dict
        The taught images, already moved to the part (``score_mean``, ``score_std``,
        ``score_mode_<i>``, ``score_mode_lot``).

    Returns
    -------
    taught : dict
        A copy with ``score_mean`` replaced (``taught`` itself when it has no modes or
        nothing is judged).
    coefficients : ndarray of shape (m,) or None
    """
    keys = mode_keys(taught)
    mean, std = taught.get("score_mean"), taught.get("score_std")
    if not keys or mean is None or std is None or "score_mode_lot" not in taught \
            or np.shape(mean) != np.shape(score):
        return taught, None
    sel = np.asarray(mask, bool)
    if not sel.any():
        return taught, None
    modes = np.stack([np.asarray(taught[k], np.float32) for k in keys])  # (m, H, W)
    mean = np.asarray(mean, np.float32)
    resid = np.asarray(score, np.float64)[sel] - mean[sel]
    c = fit_modes(resid, np.asarray(std, np.float64)[sel], modes[:, sel],
                  np.asarray(taught["score_mode_lot"], np.float64).reshape(-1, len(keys)))
    out = dict(taught)
    out["score_mean"] = (mean + np.tensordot(c.astype(np.float32), modes, axes=1)
                         ).astype(np.float32)
    return out, c

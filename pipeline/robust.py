"""Robust location and scale: median and the median absolute deviation scaled to σ.

One helper for every place that estimates a noise level or a spread from data that may
hold a few outliers (defects, hot pixels, structure): the part finder's free-field
statistics, k·MAD thresholds, design-feature detection, the multiplexed camera noise.
"""

from __future__ import annotations

import numpy as np

__all__ = ["MAD_TO_SIGMA", "mad_sigma", "median_sigma"]

#: Scale of the median absolute deviation to σ for normal data (1 / Φ⁻¹(3/4)).
MAD_TO_SIGMA = 1.4826


def mad_sigma(values, *, center: float | np.ndarray | None = None, axis: int | None = None):
    """σ estimated as 1.4826 · median(|values − center|).

    Parameters
    ----------
    values : array_like of any shape
    center : float or ndarray, optional
        The location the deviations are taken from (a scalar, or an array that
        broadcasts against ``values``, e.g. the median along ``axis`` kept per pixel);
        default the median of ``values`` (along ``axis``). Give ``0.0`` for data known
        to be centred (differences, demultiplexed entries).
    axis : int, optional
        Reduce along this axis only; default over all values.

    Returns
    -------
    float, or an ndarray (``values``'s shape less ``axis``, a float dtype: that of
    ``values``, float64 for integers) when ``axis`` is given
    """
    v = np.asarray(values)
    if v.dtype.kind != "f":
        v = v.astype(np.float64)
    if axis is None:
        v = v.ravel()
        c = float(np.median(v)) if center is None else float(center)
        return MAD_TO_SIGMA * float(np.median(np.abs(v - c)))
    # A scalar centre stays a Python float (a 0-d float64 array would promote float32 data).
    ca: float | np.ndarray = (np.median(v, axis=axis, keepdims=True) if center is None
                              else center if isinstance(center, np.ndarray) else float(center))
    return MAD_TO_SIGMA * np.median(np.abs(v - ca), axis=axis)


def median_sigma(values) -> tuple[float, float]:
    """Median and :func:`mad_sigma` (σ for normal data) of ``values`` (any shape)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    med = float(np.median(v))
    return med, MAD_TO_SIGMA * float(np.median(np.abs(v - med)))

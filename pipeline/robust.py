"""Robust location and scale: median and the median absolute deviation scaled to σ.

One helper for every place that estimates a noise level or a spread from data that may
hold a few outliers (defects, hot pixels, structure): the part finder's free-field
statistics, k·MAD thresholds, design-feature detection, the multiplexed camera noise.
"""

from __future__ import annotations

import numpy as np

__all__ = ["MAD_TO_SIGMA", "highpass_sigma", "mad_sigma", "median_sigma"]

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


def highpass_sigma(image, mask=None, *, lag: int = 1, min_pairs: int = 16) -> float:
    """σ of an image's sample-to-sample (high-pass) fluctuation, robust to local outliers.

    The second differences along rows and columns (``v[i-1] - 2·v[i] + v[i+1]``, all
    three samples inside ``mask``) cancel whatever varies slowly across the image —
    structure, a gradual drift, a smooth deviation of the part's shape, locally a plane —
    and keep what changes from one sample to the next: the acquisition noise. Their
    :func:`mad_sigma` (centred on 0) over √6 is the σ of uncorrelated noise of that
    level; for noise correlated between neighbours it is lower, so compare it only with
    the same statistic of the same kind of image (e.g. a residual at teach time against
    one at inspection).

    Parameters
    ----------
    image : array_like of shape (H, W)
    mask : array_like of bool, shape (H, W), optional
        Samples to use; default all.
    lag : int
        Distance of the three samples of a second difference (``v[i-lag] - 2·v[i] +
        v[i+lag]``); white noise gives the same σ at every lag, structure a larger one
        at a larger lag.
    min_pairs : int
        Fewer second differences inside ``mask`` than this give NaN.

    Returns
    -------
    float
        The σ, NaN when there are too few pairs.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> ramp = np.add.outer(np.arange(64.0), np.arange(64.0))  # slow: cancelled
    >>> round(highpass_sigma(ramp + rng.normal(0, 0.5, (64, 64))), 1)
    0.5
    """
    v = np.asarray(image, dtype=np.float64)
    if v.ndim != 2:
        raise ValueError(f"image must be 2-D, got shape {v.shape}")
    m = np.ones(v.shape, bool) if mask is None else np.asarray(mask, bool)
    if m.shape != v.shape:
        raise ValueError(f"mask {m.shape} and image {v.shape} differ in shape")
    if lag < 1:
        raise ValueError(f"lag must be >= 1, got {lag}")
    a, b = slice(None, -2 * lag), slice(lag, -lag)
    c = slice(2 * lag, None)
    dx = (v[:, a] - 2.0 * v[:, b] + v[:, c])[m[:, a] & m[:, b] & m[:, c]]
    dy = (v[a, :] - 2.0 * v[b, :] + v[c, :])[m[a, :] & m[b, :] & m[c, :]]
    d = np.concatenate([dx, dy])
    d = d[np.isfinite(d)]
    if d.size < min_pairs:
        return float("nan")
    return mad_sigma(d, center=0.0) / float(np.sqrt(6.0))

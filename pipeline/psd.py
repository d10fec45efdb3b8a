"""PSD-signal processing: Frobenius norm of the Jacobian of the mean deflection (thesis Sec. 6.2).

A position sensitive detector gives, per scan position m = (m, n), only the
centre of gravity w(m) = (w_x, w_y) of the deflection distribution. A defect
that moves the peak of the distribution between neighbouring positions shows
as a large spatial derivative of w; the inspection image is ||J_w(m)||_F
(Eq. 6.21-6.25), the four partial derivatives estimated with the 3 x 3 Sobel
kernels of Eq. 6.23.

Design: OpenCV's ``Sobel`` filters both channels of w in one call per axis
(SIMD, no Python loop); the kernels are used unnormalised as in Eq. 6.22, so
a linear ramp of slope s per pixel yields 8 s (gain 2 of the central
difference times 4 of the [1, 2, 1] smoothing). Positions without a full 3 x 3
neighbourhood (the one-pixel border) are 0, as in
``pipeline.gradient.deflection_gradient``.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from pipeline._validate import as_real_array

__all__ = ["SOBEL_GAIN", "jacobian_frobenius"]

#: Response of the unnormalised 3 x 3 Sobel kernel to a unit-slope ramp.
SOBEL_GAIN = 8.0


def jacobian_frobenius(w) -> np.ndarray:
    """Frobenius norm of the Jacobian of the mean deflection field (Eq. 6.21-6.25).

    Parameters
    ----------
    w : array_like of shape (M, N, 2)
        Mean deflection per scan position: ``w[..., 0]`` the x-tangent,
        ``w[..., 1]`` the y-tangent (any real dtype, finite).

    Returns
    -------
    ndarray of shape (M, N), float32
        sqrt((S_m ** w_x)^2 + (S_n ** w_x)^2 + (S_m ** w_y)^2 + (S_n ** w_y)^2)
        with the unnormalised Sobel kernels (a unit ramp gives ``SOBEL_GAIN``);
        0 on the one-pixel border.

    Raises
    ------
    ValueError
        Wrong shape, non-real dtype or NaN/inf values.

    Examples
    --------
    >>> import numpy as np
    >>> n = np.arange(6, dtype=np.float32)
    >>> w = np.zeros((5, 6, 2), np.float32); w[..., 0] = 0.01 * n   # x-tangent ramp along n
    >>> round(float(jacobian_frobenius(w)[2, 2]), 6)
    0.08
    """
    arr = as_real_array(w, "w", 3, min_shape=(1, 1, 2))
    if arr.shape[2] != 2:
        raise ValueError(
            f"w: expected shape (M, N, 2) holding the (x, y) mean deflection, got {arr.shape}"
        )
    depth = cv2.CV_64F if arr.dtype == np.float64 else cv2.CV_32F
    src: np.ndarray[Any, np.dtype[np.floating[Any]]] = np.ascontiguousarray(
        arr, dtype=np.float64 if depth == cv2.CV_64F else np.float32)
    M, N = src.shape[:2]
    out = np.zeros((M, N), np.float32)
    if M < 3 or N < 3:
        return out
    # Derivative along rows (m) and along columns (n), both channels at once.
    d_m = cv2.Sobel(src, depth, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
    d_n = cv2.Sobel(src, depth, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
    sq = cv2.multiply(d_m, d_m)
    sq = cv2.add(sq, cv2.multiply(d_n, d_n))
    norm = np.sqrt(sq[..., 0] + sq[..., 1])
    out[1:-1, 1:-1] = norm[1:-1, 1:-1]
    return out

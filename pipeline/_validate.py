"""Input checks shared by the pipeline's public functions.

Every check raises ``ValueError`` naming the argument, what was found and what
is expected, so a caller can fix the call without reading the source.
"""

from __future__ import annotations

import numpy as np

# Real dtypes the pipeline computes on directly; others are refused rather than
# silently cast (a bool or complex "deflection map" is a caller's bug).
_NUMERIC_KINDS = "fiu"


def as_real_array(x, name: str, ndim: int, *, min_shape: tuple[int, ...] | None = None):
    """Return ``x`` as a real ndarray of ``ndim`` dimensions, checked for NaN/inf."""
    arr = np.asarray(x)
    if arr.dtype.kind not in _NUMERIC_KINDS:
        raise ValueError(
            f"{name}: dtype {arr.dtype} is not a real number type; "
            "pass float32, float64 or an unsigned/signed integer array"
        )
    if arr.ndim != ndim:
        raise ValueError(f"{name}: expected {ndim} dimensions, got shape {arr.shape}")
    if min_shape is not None:
        for axis, (have, need) in enumerate(zip(arr.shape, min_shape, strict=True)):
            if have < need:
                raise ValueError(
                    f"{name}: axis {axis} has length {have}, needs at least {need} "
                    f"(shape {arr.shape})"
                )
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise ValueError(f"{name}: contains {bad} NaN or infinite value(s); replace or mask them")
    return arr


def as_bool_mask(x, name: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Return ``x`` as a bool mask (integers: non-zero is True) of ``shape``, or of any
    2-D shape when ``shape`` is None."""
    arr = np.asarray(x)
    if shape is None and arr.ndim != 2:
        raise ValueError(f"{name}: expected a 2-D mask (H, W), got shape {arr.shape}")
    if arr.dtype != bool:
        if arr.dtype.kind not in "iu":
            raise ValueError(f"{name}: expected a bool mask, got dtype {arr.dtype}")
        arr = arr != 0
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name}: shape {arr.shape} differs from the image's {shape}")
    return arr


def check_histogram_pair(f, h) -> tuple[np.ndarray, np.ndarray]:
    """Validate two angular histograms of one shape (J, K); return them as float64."""
    f = as_real_array(f, "f", 2, min_shape=(1, 1))
    h = as_real_array(h, "h", 2, min_shape=(1, 1))
    if f.shape != h.shape:
        raise ValueError(f"f and h must have the same shape (J, K), got {f.shape} and {h.shape}")
    return np.ascontiguousarray(f, dtype=np.float64), np.ascontiguousarray(h, dtype=np.float64)


def as_float32_like(a, shape: tuple[int, ...], name: str) -> np.ndarray:
    """Return ``a`` as float32 of ``shape``: a scalar is broadcast, an array must match."""
    arr = np.asarray(a, dtype=np.float32)
    if arr.ndim == 0:
        return np.full(shape, arr, dtype=np.float32)
    if arr.shape != shape:
        raise ValueError(f"{name} must be a scalar or have shape {shape}, got {arr.shape}")
    return arr


def as_code_maps(u, v, valid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decoded display coordinates ``u``, ``v`` and their ``valid`` mask, one shape (H, W)."""
    u = np.asarray(u)
    v = np.asarray(v)
    valid = np.asarray(valid, dtype=bool)
    if u.ndim != 2 or u.shape != v.shape or u.shape != valid.shape:
        raise ValueError(
            f"u, v and valid must share one shape (H, W), got {u.shape}, {v.shape}, {valid.shape}"
        )
    return u, v, valid

"""Inverse light-field illumination: teach with a coded series, inspect one image (thesis ch. 7).

Teach (7.2.2.1): with a defect-free reference part between the light-field
generator and the telecentric camera, the coded series of Alg. 3.1 decodes for
every camera pixel the display pixel whose light the part turns parallel to the
axis. Exactly those display pixels form the inverse light field ``L̃'``
(:func:`inverse_light_field`). Showing it on the reference once more gives the
expected image; the camera pixels that are clearly lit in it form the
inspectable mask (:func:`inspectable_mask`) — steep flanks the generator cannot
serve (7.2.2.2, 7.2.2.3) are left out rather than reported as defects.

Inspect: one image under ``L̃'``. Absorbers block the light, bubbles and shape
defects turn it away from the axis, so defects are *dark* pixels inside the
mask (:func:`inspect_inverse_lf`). The method is very sensitive to the part's
pose and type (7.2.2: a 2 mm shift, a 2° tilt, a thicker vial make most of the
part dark); the global check reports that as its own reason instead of a flood
of defects.

:func:`darkness_score` (relative loss of light against an expected image) is
shared with the bright-field baselines, whose expectation is a local
background (:func:`local_background`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from pipeline._validate import as_code_maps, as_float32_like
from pipeline.multiplex import code_bit_count

__all__ = [
    "InverseLfResult",
    "darkness_score",
    "inspect_inverse_lf",
    "inspectable_mask",
    "inverse_light_field",
    "local_background",
    "teach_image_count",
]

REASON_MISALIGNED = "misaligned or wrong part type"


def teach_image_count(display_shape: tuple[int, int]) -> int:
    """Images of the inverse light-field teach: ``2(⌈log2 U⌉ + ⌈log2 V⌉) + 2``.

    Every bit is shown as pattern and complement; the ``+ 2`` are the dark frame
    and the verification image under the taught light field.

    Parameters
    ----------
    display_shape : (V, U)

    Returns
    -------
    int
    """
    n_v, n_u = display_shape
    return 2 * (code_bit_count(int(n_u)) + code_bit_count(int(n_v))) + 2


def inverse_light_field(
    u: np.ndarray, v: np.ndarray, valid: np.ndarray, *, display_shape: tuple[int, int]
) -> np.ndarray:
    """Display pixels that the reference part turns parallel to the camera axis.

    Parameters
    ----------
    u, v : ndarray of int, shape (H, W)
        Display column and row decoded per camera pixel with the reference part in place.
    valid : ndarray of bool, shape (H, W)
    display_shape : (V, U)

    Returns
    -------
    ndarray of bool, shape (V, U)
        The inverse light field ``L̃'`` as a display mask.
    """
    u, v, valid = as_code_maps(u, v, valid)
    n_v, n_u = (int(display_shape[0]), int(display_shape[1]))
    if n_v < 1 or n_u < 1:
        raise ValueError(f"display_shape must be positive, got {display_shape}")
    ok = valid & (u >= 0) & (u < n_u) & (v >= 0) & (v < n_v)
    mask = np.zeros((n_v, n_u), dtype=bool)
    mask[v[ok], u[ok]] = True
    return mask


def inspectable_mask(
    reference: np.ndarray,
    *,
    dark: np.ndarray | float = 0.0,
    noise_sigma: float | np.ndarray,
    valid: np.ndarray | None = None,
    k: float = 10.0,
    min_size: int = 4,
) -> np.ndarray:
    """Camera pixels that the taught light field lights clearly on the reference part.

    Parameters
    ----------
    reference : ndarray, shape (H, W)
        Image of the reference part under the inverse light field.
    dark : ndarray of shape (H, W) or float
        Dark frame (generator off).
    noise_sigma : float or ndarray of shape (H, W)
        Frame noise.
    valid : ndarray of bool, shape (H, W), optional
        Decoded pixels of the teach; the mask is restricted to them.
    k : float
        A pixel is inspectable when ``reference - dark >= k · noise_sigma``; with
        ``k = 10`` a pixel that loses half its light is 5 σ below its expectation.
    min_size : int
        Connected groups smaller than this are dropped (isolated lucky pixels
        cannot be inspected reliably).

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    ref = _as_image(reference, "reference")
    signal = ref - as_float32_like(dark, ref.shape, "dark")
    sigma = as_float32_like(noise_sigma, ref.shape, "noise_sigma")
    mask = signal >= k * sigma
    mask &= signal > 0
    if valid is not None:
        valid = np.asarray(valid, dtype=bool)
        if valid.shape != ref.shape:
            raise ValueError(f"valid must have shape {ref.shape}, got {valid.shape}")
        mask &= valid
    if min_size > 1 and mask.any():
        labels, n = ndimage.label(mask)
        sizes = np.bincount(labels.ravel(), minlength=n + 1)
        keep = sizes >= min_size
        keep[0] = False
        mask = keep[labels]
    return mask


def darkness_score(
    image: np.ndarray,
    expected: np.ndarray,
    mask: np.ndarray,
    *,
    dark: np.ndarray | float = 0.0,
) -> np.ndarray:
    """Relative loss of light ``clip(1 - (image - dark)/(expected - dark), 0, 1)`` inside ``mask``.

    Parameters
    ----------
    image, expected : ndarray, shape (H, W)
    mask : ndarray of bool, shape (H, W)
        Where the expectation is meaningful; the score is 0 elsewhere.
    dark : ndarray of shape (H, W) or float

    Returns
    -------
    ndarray of float32, shape (H, W)
        0 = as bright as expected, 1 = completely dark.
    """
    img = _as_image(image, "image")
    exp = _as_image(expected, "expected")
    if exp.shape != img.shape:
        raise ValueError(f"expected must have shape {img.shape}, got {exp.shape}")
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != img.shape:
        raise ValueError(f"mask must have shape {img.shape}, got {mask.shape}")
    d = as_float32_like(dark, img.shape, "dark")
    den = exp - d
    ok = mask & (den > 0)
    score = np.zeros(img.shape, dtype=np.float32)
    score[ok] = np.clip(1.0 - (img[ok] - d[ok]) / den[ok], 0.0, 1.0)
    return score


def local_background(image: np.ndarray, *, size: int = 15) -> np.ndarray:
    """Expected bright-field level: a median over a window larger than the defects.

    Parameters
    ----------
    image : ndarray, shape (H, W)
    size : int
        Odd window side in pixels; defects smaller than about ``size/2`` do not
        pull the median down.

    Returns
    -------
    ndarray of float32, shape (H, W)
    """
    img = _as_image(image, "image")
    if size < 3 or size % 2 == 0:
        raise ValueError(f"size must be an odd integer >= 3, got {size}")
    return ndimage.median_filter(img, size=size, mode="nearest").astype(np.float32)


@dataclass(frozen=True, eq=False)
class InverseLfResult:
    """Outcome of one inverse light-field inspection.

    Attributes
    ----------
    score : ndarray of float32, shape (H, W)
        :func:`darkness_score` against the taught reference image, 0 outside the mask.
    defects : ndarray of bool, shape (H, W)
        ``score >= dark_fraction`` inside the mask.
    dark_area_fraction : float
        Fraction of the inspectable mask that is dark.
    reason : str or None
        ``"misaligned or wrong part type: …"`` when the global check fails.
    """

    score: np.ndarray
    defects: np.ndarray
    dark_area_fraction: float
    reason: str | None


def inspect_inverse_lf(
    image: np.ndarray,
    reference: np.ndarray,
    mask: np.ndarray,
    *,
    dark: np.ndarray | float = 0.0,
    dark_fraction: float = 0.5,
    global_limit: float = 0.15,
) -> InverseLfResult:
    """Inspect one image under the taught inverse light field.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        The inspection image.
    reference : ndarray, shape (H, W)
        The reference part's image under the same light field (taught).
    mask : ndarray of bool, shape (H, W)
        Inspectable pixels (:func:`inspectable_mask`).
    dark : ndarray of shape (H, W) or float
    dark_fraction : float
        A pixel is dark when it lost at least this fraction of its expected light.
    global_limit : float
        When more than this fraction of the inspectable area is dark, the part as a
        whole does not match the taught one (shifted, tilted, wrong type, wrong
        index): the result carries that reason. On the simulated biconvex lens a
        bubble, an absorber or a 1.5 mm shape cut darken 0.2-1.3 % of the
        inspectable area, while a 2 mm lateral shift darkens 54 %, IOR +10 % 31 %
        and a vial with a 1.3 mm instead of 1.0 mm wall 22 % (7.2.2).

    Returns
    -------
    InverseLfResult
    """
    if not 0 < dark_fraction <= 1:
        raise ValueError(f"dark_fraction must lie in (0, 1], got {dark_fraction}")
    if not 0 < global_limit < 1:
        raise ValueError(f"global_limit must lie in (0, 1), got {global_limit}")
    score = darkness_score(image, reference, mask, dark=dark)
    mask = np.asarray(mask, dtype=bool)
    defects = mask & (score >= dark_fraction)
    area = int(mask.sum())
    fraction = float(defects.sum() / area) if area else 1.0
    reason = None
    if area == 0:
        reason = f"{REASON_MISALIGNED}: the taught light field has no inspectable pixels"
    elif fraction > global_limit:
        reason = (
            f"{REASON_MISALIGNED}: {100 * fraction:.0f} % of the inspectable area is dark "
            f"(limit {100 * global_limit:.0f} %); check the part's position, tilt and type"
        )
    return InverseLfResult(score, defects, fraction, reason)


def _as_image(a: np.ndarray, name: str) -> np.ndarray:
    img = np.asarray(a, dtype=np.float32)
    if img.ndim != 2:
        raise ValueError(f"{name} must be an image of shape (H, W), got {img.shape}")
    if not np.all(np.isfinite(img)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return img

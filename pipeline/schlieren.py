"""Schlieren deflectometer: a deflection map from images under tilted collimated beams (4.3.2).

A display in the focal plane of a collimating lens turns pixel offset ``δ`` into
a collimated beam with direction tangent ``-δ / f_L`` (the ray through the lens
centre). A telecentric camera accepts only light leaving the part parallel to
the axis, so the image under illumination tangent ``t`` is bright where the part
deflects by ``-t``: each image is one ``(j, k)`` slice of the deflection map,
with the angular axes mirrored (Helmholtz reciprocity: illumination and
observation swap roles against the laser scanner). :func:`deflection_map`
mirrors them back so that the map uses the scanner's convention and feeds
:func:`pipeline.gradient.deflection_gradient` unchanged.

Single-pixel illumination is dim; with Hadamard multiplexing
(:func:`pipeline.multiplex.multiplex_patterns`) about half of the angle pixels
are on in every image and :func:`deflection_map_multiplexed` demultiplexes
before assembling.

Bins follow ``docs/design.md``: uniform in tan α over ``[-tan α_max, +tan α_max]``,
``j`` along the y-tangent, ``k`` along the x-tangent, the centre bin undeflected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline._validate import as_float32_like
from pipeline.multiplex import Order, demultiplex

__all__ = [
    "Collimator",
    "angle_bin_tangents",
    "deflection_map",
    "deflection_map_multiplexed",
    "illumination_bins",
    "illumination_pixels",
]


def angle_bin_tangents(n_bins: int, max_angle_deg: float) -> np.ndarray:
    """Bin-centre tangents, uniform in tan α over ``[-tan α_max, +tan α_max]``.

    Parameters
    ----------
    n_bins : int
    max_angle_deg : float
        In (0, 90).

    Returns
    -------
    ndarray of float64, shape (n_bins,)
        Increasing; the centre bin of an odd count is exactly 0.
    """
    if n_bins < 1:
        raise ValueError(f"n_bins must be >= 1, got {n_bins}")
    if not 0 < max_angle_deg < 90:
        raise ValueError(f"max_angle_deg must lie in (0, 90), got {max_angle_deg}")
    t = np.tan(np.radians(max_angle_deg))
    edges = np.linspace(-t, t, n_bins + 1)
    return 0.5 * (edges[:-1] + edges[1:])


@dataclass(frozen=True)
class Collimator:
    """A display in the focal plane of a collimating lens.

    A pixel at offset ``δ`` from the axis pixel sends the collimated beam through the
    lens centre, with direction tangent ``-δ · pixel_mm / f_L``.

    Attributes
    ----------
    focal_length_mm : float
        Focal length ``f_L`` of the collimating lens.
    pixel_mm : float
        Display pixel pitch.
    axis_px : (u, v)
        Display coordinates where the optical axis meets the display.
    display_shape : (V, U)
    """

    focal_length_mm: float
    pixel_mm: float
    axis_px: tuple[float, float]
    display_shape: tuple[int, int]

    def __post_init__(self) -> None:
        if self.focal_length_mm <= 0 or self.pixel_mm <= 0:
            raise ValueError(
                f"focal_length_mm and pixel_mm must be positive, got {self.focal_length_mm}, "
                f"{self.pixel_mm}"
            )

    @classmethod
    def centred(cls, focal_length_mm: float, pixel_mm: float,
                display_shape: tuple[int, int]) -> Collimator:
        """The optical axis through the display's centre."""
        n_v, n_u = display_shape
        return cls(focal_length_mm, pixel_mm, ((n_u - 1) / 2.0, (n_v - 1) / 2.0),
                   (n_v, n_u))


def illumination_pixels(angular: tuple[int, int], max_angle_deg: float,
                        optics: Collimator) -> np.ndarray:
    """Display pixel of each illumination tangent ``(t_j, t_k)`` of the angular grid.

    Parameters
    ----------
    angular : (J, K)
    max_angle_deg : float
    optics : Collimator

    Returns
    -------
    ndarray of int32, shape (J, K, 2)
        ``[v, u]`` of the pixel that illuminates with tangent ``(t_j, t_k)``
        (``j`` along y, ``k`` along x).
    """
    focal_length_mm, pixel_mm, axis_px = optics.focal_length_mm, optics.pixel_mm, optics.axis_px
    n_j, n_k = angular
    tj = angle_bin_tangents(n_j, max_angle_deg)
    tk = angle_bin_tangents(n_k, max_angle_deg)
    pu = np.rint(axis_px[0] - focal_length_mm * tk / pixel_mm).astype(np.int64)
    pv = np.rint(axis_px[1] - focal_length_mm * tj / pixel_mm).astype(np.int64)
    n_v, n_u = optics.display_shape
    if pu.min() < 0 or pu.max() >= n_u or pv.min() < 0 or pv.max() >= n_v:
        raise ValueError(
            f"max_angle_deg={max_angle_deg} needs display pixels u {pu.min()}..{pu.max()}, "
            f"v {pv.min()}..{pv.max()} but the display is {n_u}x{n_v}; lower max_angle_deg"
        )
    if len(np.unique(pu)) < n_k or len(np.unique(pv)) < n_j:
        raise ValueError(
            f"{n_j}x{n_k} bins over ±{max_angle_deg}° fall on shared display pixels "
            f"(pitch {pixel_mm} mm, f_L {focal_length_mm} mm); use fewer bins"
        )
    out = np.empty((n_j, n_k, 2), dtype=np.int32)
    out[..., 0] = pv[:, None]
    out[..., 1] = pu[None, :]
    return out


def illumination_bins(angular: tuple[int, int], max_angle_deg: float,
                      optics: Collimator) -> np.ndarray:
    """Angle bin of every display pixel: light all pixels of a bin to illuminate it whole.

    A single display pixel per bin samples the illumination tangents sparsely when
    a bin is wider than a pixel (``2 tan α_max / K > pixel_mm / f_L``): deflections
    between the lit pixels would be missed. Lighting every pixel whose tangent
    ``-δ / f_L`` falls into the bin integrates the bin like the scanner's detector
    element does. The arguments are those of :func:`illumination_pixels`.

    Returns
    -------
    ndarray of int32, shape (V, U)
        ``j · K + k`` of the illumination tangent bin ``(t_j, t_k)`` each pixel
        serves, ``-1`` for pixels beyond ``±tan α_max``.
    """
    focal_length_mm, pixel_mm, axis_px = optics.focal_length_mm, optics.pixel_mm, optics.axis_px
    n_j, n_k = angular
    if n_j < 1 or n_k < 1:
        raise ValueError(f"angular must be >= 1 bins per axis, got {angular}")
    if not 0 < max_angle_deg < 90:
        raise ValueError(f"max_angle_deg must lie in (0, 90), got {max_angle_deg}")
    t_max = np.tan(np.radians(max_angle_deg))
    n_v, n_u = optics.display_shape
    tu = -(np.arange(n_u) - axis_px[0]) * pixel_mm / focal_length_mm
    tv = -(np.arange(n_v) - axis_px[1]) * pixel_mm / focal_length_mm
    k = np.floor((tu + t_max) / (2 * t_max) * n_k).astype(np.int64)
    j = np.floor((tv + t_max) / (2 * t_max) * n_j).astype(np.int64)
    ok = (j[:, None] >= 0) & (j[:, None] < n_j) & (k[None, :] >= 0) & (k[None, :] < n_k)
    labels = np.where(ok, j[:, None] * n_k + k[None, :], -1).astype(np.int32)
    present = np.unique(labels[labels >= 0])
    if present.size < n_j * n_k:
        raise ValueError(
            f"{n_j}x{n_k} bins over ±{max_angle_deg}° need tangents up to {t_max:.3f}, the "
            f"display reaches {pixel_mm * max(n_u, n_v) / 2 / focal_length_mm:.3f} at "
            f"{pixel_mm} mm/pixel and f_L {focal_length_mm} mm; lower max_angle_deg or the bins"
        )
    return labels


def deflection_map(
    images: np.ndarray,
    *,
    dark: np.ndarray | float = 0.0,
    flat: np.ndarray | float = 1.0,
    mirror: bool = True,
) -> np.ndarray:
    """Assemble a deflection map from one image per illumination angle.

    Parameters
    ----------
    images : ndarray, shape (J, K, H, W)
        ``images[j, k]`` taken under illumination tangent ``(t_j, t_k)``
        (:func:`illumination_pixels`).
    dark : ndarray of shape (H, W) or float
        Dark frame, subtracted.
    flat : ndarray of shape (H, W) or float
        Signal of a pixel that receives the whole undeflected beam (no part,
        centre bin), so that the map holds the fraction of the beam per bin like
        the scanner's.
    mirror : bool
        Flip both angular axes (reciprocity, see the module docstring): light
        seen under illumination tangent ``t`` was deflected by ``-t``, and
        ``t_{J-1-j} = -t_j``. With ``False`` the map is indexed by illumination
        tangent.

    Returns
    -------
    ndarray of float32, shape (H, W, J, K)
        Non-negative.
    """
    g = np.asarray(images, dtype=np.float32)
    if g.ndim != 4:
        raise ValueError(f"images must have shape (J, K, H, W), got {g.shape}")
    h, w = g.shape[2:]
    d = as_float32_like(dark, (h, w), "dark")
    f = as_float32_like(flat, (h, w), "flat")
    if np.any(f <= 0):
        raise ValueError("flat must be positive everywhere (a pixel without light cannot be used)")
    a = (g - d) / f
    np.maximum(a, 0.0, out=a)
    if mirror:
        a = a[::-1, ::-1]
    return np.ascontiguousarray(a.transpose(2, 3, 0, 1), dtype=np.float32)


def deflection_map_multiplexed(
    images: np.ndarray,
    angular: tuple[int, int],
    *,
    dark: np.ndarray | float = 0.0,
    flat: np.ndarray | float = 1.0,
    mirror: bool = True,
    ordering: Order = "natural",
) -> np.ndarray:
    """Assemble a deflection map from Hadamard (S-matrix) multiplexed images.

    Parameters
    ----------
    images : ndarray, shape (n, H, W)
        Images under ``multiplex_patterns(J*K, ordering=ordering)``; source
        ``q = j*K + k`` is the pixel of illumination tangent ``(t_j, t_k)``.
    angular : (J, K)
    dark, flat, mirror
        As for :func:`deflection_map`. ``dark`` is the generator-off frame; it is
        subtracted from every multiplexed image before demultiplexing.
    ordering : {"natural", "sequency"}

    Returns
    -------
    ndarray of float32, shape (H, W, J, K)
    """
    g = np.asarray(images, dtype=np.float32)
    if g.ndim != 3:
        raise ValueError(f"images must have shape (n, H, W), got {g.shape}")
    n_j, n_k = angular
    h, w = g.shape[1:]
    d = as_float32_like(dark, (h, w), "dark")
    single = demultiplex(g - d, n_j * n_k, ordering=ordering)
    return deflection_map(single.reshape(n_j, n_k, h, w), dark=0.0, flat=flat, mirror=mirror)

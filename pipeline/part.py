"""The part's outline in a light-field measurement, relative to the empty field.

A part is found per acquisition from what it does to the light *relative to the free
field*, not from a taught mask, so a shifted part is still masked right. A sample is
disturbed when its beam differs from a free-field beam by more than ``k`` robust
standard deviations of the data's own scatter:

* deflection maps (laser scanner, schlieren; :func:`deflection_part_mask`): the fraction
  of the beam's power in the undeflected bin (a ratio within one sample, so laser-power
  drift cancels) and the transmitted power relative to its own line's free-field level
  (drift is per line);
* PSD means (:func:`psd_part_mask`): the mean deflection against the PSD's noise
  (estimated from second differences, blind to smooth deflection).

What no measurement can see — a locally parallel, non-absorbing slab (a gob's central
column, a cover's flat zone, the middle of a door pane) sends the beam on as the empty
field does — is completed geometrically (:func:`outline_from_disturbance`): by default
the outline is the convex hull of everything the part disturbs (right for lenses,
plates, covers, gobs, vials); ``fill`` only fills enclosed holes (:func:`part_mask`),
for concave parts.

Any sample whose beam meets the part is disturbed, so the found outline runs a beam
radius outside the part and its outer samples hold beams the rim cuts — the most intense
edge of the image. :func:`beam_inside` keeps only samples whose whole beam (and those of
the neighbours a gradient compares it with) lies on the part: the outline a recipe's
edge margin is measured from.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.ndimage import distance_transform_edt, median_filter

from pipeline.robust import median_sigma

__all__ = ["beam_inside", "deflection_part_mask", "outline_from_disturbance", "part_mask",
           "psd_part_mask"]


def part_mask(background: np.ndarray) -> np.ndarray:
    """The part: every pixel not in a ``background`` region that touches the border.

    Parameters
    ----------
    background : ndarray of shape (M, N), bool
        Pixels where the light passed undisturbed.

    Returns
    -------
    ndarray of shape (M, N), bool
        All True when no background touches the border (the part fills the field).
    """
    _, labels = cv2.connectedComponents(background.astype(np.uint8), connectivity=4)
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    border = border[(border > 0)]
    if border.size == 0:
        return np.ones(background.shape, bool)
    return ~np.isin(labels, border)


def outline_from_disturbance(
    disturbed: np.ndarray, *, completion: str = "hull", min_fraction: float = 0.01
) -> np.ndarray:
    """The part, from the samples where it visibly disturbs the beam.

    Parameters
    ----------
    disturbed : ndarray of shape (M, N), bool
        Samples whose beam differs from a free-field beam.
    completion : {"hull", "fill"}, optional
        ``hull``: the convex hull of the disturbed samples — it also covers what the part
        does not visibly disturb (flat, clear zones between visible ones, even where they
        reach the outline). ``fill``: every sample not in a free region that touches the
        field's border (:func:`part_mask`), for concave parts.
    min_fraction : float, optional
        Connected groups of disturbed samples smaller than this fraction of the largest
        are dropped first: stray specks (dust on the bench, a noise outlier) are no part.

    Returns
    -------
    ndarray of shape (M, N), bool
        All False when nothing is disturbed.
    """
    dist = np.asarray(disturbed, bool)
    if dist.ndim != 2:
        raise ValueError(f"disturbed: expected (M, N), got shape {dist.shape}")
    if completion not in ("hull", "fill"):
        raise ValueError(f"completion must be 'hull' or 'fill', got {completion!r}")
    n, labels, stats, _ = cv2.connectedComponentsWithStats(dist.astype(np.uint8), connectivity=8)
    if n < 2:
        return np.zeros(dist.shape, bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.zeros(n, bool)
    keep[1:] = areas >= min_fraction * areas.max()
    kept = keep[np.asarray(labels)]
    if completion == "fill":
        return part_mask(~kept)
    ys, xs = np.nonzero(kept)
    hull = cv2.convexHull(np.column_stack([xs, ys]).astype(np.int32))
    out = np.zeros(dist.shape, np.uint8)
    cv2.fillConvexPoly(out, hull, 1)
    return out.astype(bool) | kept


def deflection_part_mask(
    counts: np.ndarray, *, k: float = 6.0, completion: str = "hull",
    free_fraction: float | None = None, full_scale: float | None = None,
) -> np.ndarray:
    """The part in a deflection map: where the beam is not a free-field beam.

    A sample's beam is free when (1) the share of its power in the undeflected bin is
    within ``k`` robust σ of the free field's share — a ratio inside one sample, so
    laser-power drift cancels — and (2) its total power is within ``k`` robust σ of its
    own line's free-field level (drift changes from line to line, not along one). Both
    levels and spreads come from the data (median and MAD over the samples that keep
    most of their power undeflected); a part that deflects every beam fills the field.

    Parameters
    ----------
    counts : ndarray of shape (M, N, J, K)
        Detector counts (or beam-power fractions); odd J, K, bin ``(J//2, K//2)``
        undeflected.
    k : float, optional
        Robust standard deviations from the free field that count as disturbed.
    completion : {"hull", "fill"}, optional
        See :func:`outline_from_disturbance`.
    free_fraction : float, optional
        Legacy fixed level: a sample is undeflected when at least this share of its
        power is in the undeflected bin (replaces the data-derived level (1)).
    full_scale : float, optional
        The ADC's full scale: a sample whose undeflected bin reaches it is clipped, so its
        power is only a lower bound — it is taken as transmitted and left out of the
        free-field statistics (its scatter is the clipping's, not the beam's).

    Returns
    -------
    ndarray of shape (M, N), bool
    """
    c = np.asarray(counts)
    if c.ndim != 4 or c.shape[2] % 2 == 0 or c.shape[3] % 2 == 0:
        raise ValueError(f"counts: expected (M, N, J, K) with odd J, K, got shape {c.shape}")
    m_lines = c.shape[0]
    power = c.sum(axis=(2, 3), dtype=np.float64)
    centre = c[:, :, c.shape[2] // 2, c.shape[3] // 2].astype(np.float64)
    share = np.divide(centre, power, out=np.zeros_like(power), where=power > 0)
    mostly_straight = share > 0.5
    if not mostly_straight.any():
        return np.ones(power.shape, bool)
    # Counts are quantised: no scatter is taken as smaller than one count.
    unit = 1.0 if c.dtype.kind in "iu" else 0.0
    one_count = unit / max(float(np.median(power[mostly_straight])), 1e-12)
    if free_fraction is None:
        s0, s_sigma = median_sigma(share[mostly_straight])
        straight = share >= s0 - k * max(s_sigma, one_count, 1e-9)
    else:
        straight = share >= free_fraction
    if not straight.any():
        return np.ones(power.shape, bool)
    # Free-field level per line: the laser's power drifts from line to line, not along
    # one. The relative scatter (shot noise) is one for the field, estimated over all
    # free samples; samples clipped at full scale are only a lower bound on the power.
    clipped = (centre >= full_scale if full_scale is not None
               else np.zeros(power.shape, bool))
    reference = straight & ~clipped
    if not reference.any():
        reference = straight
    level = np.full(m_lines, np.nan)
    for m in range(m_lines):
        free = power[m, reference[m]]
        if free.size >= 3:
            level[m] = np.median(free)
    known = np.flatnonzero(np.isfinite(level))
    if known.size == 0:
        level[:] = np.median(power[reference])
    else:
        level = np.interp(np.arange(m_lines), known, level[known])
    # Drift is slow over the lines; a line along a part's edge (beams half clipped, yet
    # undeflected) is an outlier among its neighbours: a running median over 5 lines.
    level = median_filter(level, size=min(5, m_lines), mode="nearest")
    rel = power / np.maximum(level, 1e-12)[:, None]
    t0, t_sigma = median_sigma(rel[reference])
    transmitted = (np.abs(rel - t0) <= k * max(t_sigma, one_count, 1e-9)) | clipped
    return outline_from_disturbance(~(straight & transmitted), completion=completion)


def beam_inside(
    touched: np.ndarray, x_mm: np.ndarray, y_mm: np.ndarray,
    beam_diameter_mm: float | None = None, *, reach_px: int = 0,
) -> np.ndarray:
    """The part where the whole beam lies on it, from the samples the part touches.

    A free-field test calls a sample disturbed as soon as any of its beam meets the
    part, so the outline it finds runs up to a beam radius *outside* the part, and its
    outer samples hold beams cut by the rim — the most intense edge of the image. The
    nearest free sample's beam misses the part, so the part's edge lies at least a beam
    radius inside that sample's centre and at most one sampling pitch further in; a
    sample's beam lies wholly on the part when its centre is at least one pitch plus one
    beam diameter from every free sample centre. The recipe's edge margin is then
    measured from this outline, as from a part found by its fully covered beams.

    Parameters
    ----------
    touched : ndarray of shape (M, N), bool
        Samples whose beam meets the part (e.g. :func:`deflection_part_mask`).
    x_mm : ndarray of shape (N,)
        Sample centres along a line.
    y_mm : ndarray of shape (M,)
        Line positions.
    beam_diameter_mm : float, optional
        The beam's diameter on the part; ``None`` (unknown) counts only the pitch.
    reach_px : int, optional
        Samples (4-neighbour steps) the score at a sample compares it with — 1 for the
        central-difference gradient: kept only where all of them hold whole beams.

    Returns
    -------
    ndarray of shape (M, N), bool
        ``touched`` less the band of partly covered beams. A part that covers the whole
        border of the field keeps its samples along it (nothing free is seen beyond).
    """
    t = np.asarray(touched, bool)
    x, y = np.asarray(x_mm, np.float64), np.asarray(y_mm, np.float64)
    if t.ndim != 2 or x.shape != (t.shape[1],) or y.shape != (t.shape[0],):
        raise ValueError(f"touched {t.shape}, x_mm {x.shape}, y_mm {y.shape}: expected "
                         "(M, N), (N,), (M,)")
    beam = 0.0 if beam_diameter_mm is None else float(beam_diameter_mm)
    if not beam >= 0:
        raise ValueError(f"beam_diameter_mm must be >= 0, got {beam_diameter_mm}")
    if reach_px < 0:
        raise ValueError(f"reach_px must be >= 0 samples, got {reach_px}")
    if t.all() or not t.any():
        return t.copy()
    dx = float(np.median(np.abs(np.diff(x)))) if x.size > 1 else 1.0
    dy = float(np.median(np.abs(np.diff(y)))) if y.size > 1 else dx
    dx, dy = (dx or dy or 1.0), (dy or dx or 1.0)
    # Where the field's border also holds free samples the part lies within the field,
    # and a touched sample on the border is a rim sample like any other: beyond the
    # field counts as free. Only a part that covers the whole border may go on past it.
    border = np.concatenate([t[0], t[-1], t[:, 0], t[:, -1]])
    if not border.all():
        t_pad = np.pad(t, 1, constant_values=False)
        distance = distance_transform_edt(t_pad, sampling=(dy, dx))[1:-1, 1:-1]
    else:
        distance = distance_transform_edt(t, sampling=(dy, dx))
    # A small tolerance so a sample exactly on the bound (grid arithmetic) stays.
    inside = t & (distance >= max(dx, dy) + beam - 1e-9 * max(dx, dy))
    if reach_px:
        # A score from neighbour differences is the rim's as long as one of the samples
        # it compares holds a cut beam: its own support must lie wholly on the part.
        cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
        pad = 0 if border.all() else 1
        padded = np.pad(inside, pad, constant_values=False).astype(np.uint8)
        grown = cv2.erode(padded, cross, iterations=int(reach_px), borderValue=1)
        inside = grown[pad:grown.shape[0] - pad, pad:grown.shape[1] - pad].astype(bool)
    return inside


#: Φ⁻¹(0.625): the 25th percentile of |x| for x ~ N(0, 1).
_Q25_ABS_NORMAL = 0.31864


def psd_part_mask(
    w: np.ndarray, *, k: float = 6.0, completion: str = "hull", free_tan: float | None = None,
) -> np.ndarray:
    """The part in PSD means: where the mean deflection exceeds the PSD's noise.

    The noise σ is estimated from second differences along both axes (blind to the
    smooth deflection of a lens or a curved pane) by the 25th percentile of their
    magnitude, which stays right with up to three quarters of the samples on structure
    (ripples, prism rows); the free-field offset is the median of the samples within
    ``k``·σ of zero.

    Parameters
    ----------
    w : ndarray of shape (M, N, 2)
        Mean deflection tangents (x, y).
    k : float, optional
        Standard deviations of the noise that count as disturbed.
    completion : {"hull", "fill"}, optional
        See :func:`outline_from_disturbance`.
    free_tan : float, optional
        Legacy fixed level: free where the deflection's tangent is at most this.

    Returns
    -------
    ndarray of shape (M, N), bool
    """
    v = np.asarray(w, np.float64)
    if v.ndim != 3 or v.shape[2] != 2:
        raise ValueError(f"w: expected (M, N, 2), got shape {v.shape}")
    if free_tan is None:
        d2 = [v[:, :-2] - 2 * v[:, 1:-1] + v[:, 2:], v[:-2] - 2 * v[1:-1] + v[2:]]
        diffs = np.concatenate([np.abs(d).ravel() for d in d2])
        # Var(x₋ − 2x + x₊) = 6σ² for white noise.
        sigma = (float(np.percentile(diffs, 25)) / _Q25_ABS_NORMAL / np.sqrt(6.0)
                 if diffs.size else 0.0)
        level = k * sigma
    else:
        level = float(free_tan)
    near_zero = np.hypot(v[..., 0], v[..., 1]) <= level
    offset = np.median(v[near_zero], axis=0) if near_zero.any() else np.zeros(2)
    free = np.hypot(v[..., 0] - offset[0], v[..., 1] - offset[1]) <= level
    return outline_from_disturbance(~free, completion=completion)

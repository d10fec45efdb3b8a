"""Lens metrology from the mean-deflection field: focal length, decentration, prism.

A collimated beam that enters a lens at height ``r`` (in the plane normal to the
beam) leaves it, to first order, with the tangent

    tan α = −K (r − r_c) + p                                          (1)

where ``K`` is the lens's 2×2 power matrix (``K = I/f`` for a rotationally symmetric
lens of effective focal length ``f``), ``r_c`` the lens's mechanical centre and ``p``
the prism (the deviation of the beam that hits the mechanical centre). The beam
through the *optical* centre ``r₀ = r_c + K⁻¹p`` is not deviated, so the lens's
decentration is ``r₀ − r_c``. Paraxially the slope of the exit ray against the entry
height is the power of the whole lens — the effective focal length (EFL), not the back
focal length: the exit ray meets the entering ray's height at the rear principal plane
and the axis one EFL behind it.

The measured field of a real lens also carries its aberrations (spherical aberration
grows as r³ and r⁵; a tilted lens adds coma, even in r), so the fit adds them as
nuisance terms — a 2-D polynomial per tangent component to degree ``degree`` in the
normalised offsets from ``r_c`` — and reads ``K`` and ``p`` off its linear and constant
terms: over an aperture symmetric about ``r_c`` the even terms do not bias the odd
ones and the cubic terms take the spherical aberration out of the linear one.

The fit is iteratively reweighted least squares with Tukey's biweight on the length
of each sample's residual vector, scaled by the residuals' median absolute deviation
(MAD): a defect or a clipped rim beam that escaped the caller's mask is down-weighted
to zero, the thousands of good beams decide.

Public functions take and return plain arrays; see each function for the shapes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["LensFit", "beam_edge_samples", "beam_moments", "beam_scatter", "bin_crossings",
           "fit_lens", "fit_lens_points", "misdirected", "power_map", "thick_lens_efl"]


@dataclass(frozen=True)
class LensFit:
    """A fitted mean-deflection field (:func:`fit_lens`).

    Attributes
    ----------
    focal_mm : float
        Effective focal length 1 / P̄, P̄ the mean of the power matrix's diagonal (1/mm).
    power_dpt : float
        P̄ in dioptres (1000 · P̄).
    astigmatism_dpt : float
        Difference of the power matrix's eigenvalues (dioptres): 0 for a rotationally
        symmetric lens met along its axis; a tilted or toric lens shows it.
    centre_mm : tuple of float
        The mechanical centre ``r_c`` (x, y) the fit was expanded about.
    decenter_mm : tuple of float
        ``r₀ − r_c`` (x, y): where the undeviated beam enters, from the mechanical centre.
    prism : tuple of float
        ``p`` (x, y), the exit tangent of the beam through the mechanical centre.
    tilt_deg : tuple of float
        ``atan(p)`` (x, y) in degrees: the prism's deviation.
    residual_rms_mrad : float
        RMS residual per tangent component of the samples that kept weight (mrad).
    n_used : int
        Samples with a non-zero final weight.
    power_matrix : ndarray of shape (2, 2)
        ``K`` (1/mm), rows (x, y) of the tangent, columns (x, y) of the offset.
    coefficients : ndarray of shape (2, T)
        Polynomial coefficients per tangent component (x, y), terms of :func:`_terms`.
    radius_mm : float
        The normalising radius of the polynomial terms.
    degree : int
    """

    focal_mm: float
    power_dpt: float
    astigmatism_dpt: float
    centre_mm: tuple[float, float]
    decenter_mm: tuple[float, float]
    prism: tuple[float, float]
    tilt_deg: tuple[float, float]
    residual_rms_mrad: float
    n_used: int
    power_matrix: np.ndarray
    coefficients: np.ndarray
    radius_mm: float
    degree: int
    #: 1σ of ``focal_mm`` from the fit's residuals (mm): its precision on this part.
    focal_sigma_mm: float = float("nan")
    #: 1σ of ``decenter_mm`` (x, y) (mm).
    decenter_sigma_mm: tuple[float, float] = (float("nan"), float("nan"))

    def evaluate(self, x_mm: np.ndarray, y_mm: np.ndarray) -> np.ndarray:
        """The fitted field at points ``x_mm``, ``y_mm`` (same shape S) → (S..., 2) tangents."""
        u = (np.asarray(x_mm, np.float64) - self.centre_mm[0]) / self.radius_mm
        v = (np.asarray(y_mm, np.float64) - self.centre_mm[1]) / self.radius_mm
        a = _terms(u.ravel(), v.ravel(), self.degree)
        return np.stack([a @ self.coefficients[0], a @ self.coefficients[1]],
                        axis=-1).reshape(*np.shape(u), 2)

    def content(self) -> dict[str, object]:
        """The result record's ``optics`` object (ARCHITECTURE.md, third release)."""
        return {"focal_mm": round(self.focal_mm, 4), "power_dpt": round(self.power_dpt, 5),
                "decenter_mm": [round(v, 4) for v in self.decenter_mm],
                "tilt_deg": [round(v, 4) for v in self.tilt_deg],
                "residual_rms_mrad": round(self.residual_rms_mrad, 4),
                "astigmatism_dpt": round(self.astigmatism_dpt, 5),
                "centre_mm": [round(v, 4) for v in self.centre_mm],
                "samples": self.n_used,
                "sigma": {"focal_mm": _r(self.focal_sigma_mm, 5),
                          "decenter_mm": [_r(v, 5) for v in self.decenter_sigma_mm]}}


def _r(v: float, nd: int) -> float | None:
    return round(v, nd) if math.isfinite(v) else None


def _terms(u: np.ndarray, v: np.ndarray, degree: int) -> np.ndarray:
    """Monomials uⁱvʲ, i + j ≤ degree, ordered (1, u, v, u², uv, v², ...) → (S, T)."""
    cols = [u ** (d - j) * v ** j for d in range(degree + 1) for j in range(d + 1)]
    return np.stack(cols, axis=1)


def _gradient_map(degree: int) -> np.ndarray:
    """L (2T, G): the free coefficients (x then y, :func:`_terms` order) of the gradient of
    a potential W = Σ γ uᵃvᵇ, 1 ≤ a + b ≤ degree + 1 (a curl-free field)."""
    n_terms = (degree + 1) * (degree + 2) // 2
    monos = [(d - b, b) for d in range(1, degree + 2) for b in range(d + 1)]
    lmat = np.zeros((2 * n_terms, len(monos)))
    for g, (a, b) in enumerate(monos):
        d = a + b - 1
        if a:
            lmat[d * (d + 1) // 2 + b, g] = a
        if b:
            lmat[n_terms + d * (d + 1) // 2 + b - 1, g] = b
    return lmat


def beam_moments(deflection_map: np.ndarray, max_angle_deg: float) -> tuple[
        np.ndarray, np.ndarray, np.ndarray]:
    """Each beam's centroid on the detector as tangents, its power and its spread.

    Parameters
    ----------
    deflection_map : ndarray of shape (M, N, J, K)
        Counts (or power) per detector bin; bins uniform in tan α over ±tan(max_angle),
        J along the y-tangent, K along the x-tangent.
    max_angle_deg : float
        The detector's half range (degrees), > 0 and < 90.

    Returns
    -------
    w : ndarray of shape (M, N, 2), float32
        Mean tangent (x, y) of each beam; 0 where no power arrived.
    power : ndarray of shape (M, N), float32
        Summed counts of each beam (its transmitted power).
    spread : ndarray of shape (M, N), float32
        RMS distance of the beam's power from its centroid (tangent units; 0 for a beam
        wholly in one bin, NaN where no power arrived): what a scatterer widens.

    Raises
    ------
    ValueError
        For a map that is not 4-D or a range outside (0, 90) degrees.
    """
    dm = np.asarray(deflection_map)
    if dm.ndim != 4:
        raise ValueError(f"deflection_map must be (M, N, J, K), got shape {dm.shape}")
    if not 0.0 < max_angle_deg < 90.0:
        raise ValueError(f"max_angle_deg must lie in (0, 90), got {max_angle_deg}")
    _, _, j, k = dm.shape
    t = math.tan(math.radians(max_angle_deg))
    ty = -t + (np.arange(j) + 0.5) * 2 * t / j
    tx = -t + (np.arange(k) + 0.5) * 2 * t / k
    px = dm.sum(axis=2, dtype=np.float64)  # (M, N, K): the x-tangent marginal
    py = dm.sum(axis=3, dtype=np.float64)  # (M, N, J)
    power = px.sum(axis=2)
    safe = np.where(power > 0, power, 1.0)
    mx, my = px @ tx / safe, py @ ty / safe
    var = (px @ (tx * tx) + py @ (ty * ty)) / safe - mx * mx - my * my
    dark = power <= 0
    w = np.stack([mx, my], axis=-1)
    w[dark] = 0.0
    spread = np.sqrt(np.maximum(var, 0.0))
    spread[dark] = np.nan
    return w.astype(np.float32), power.astype(np.float32), spread.astype(np.float32)


def _points_from_grid(w: np.ndarray, x_mm: np.ndarray, y_mm: np.ndarray,
                      mask: np.ndarray) -> np.ndarray:
    """Grid samples → fit points (P, 4): x, y, component (0: x, 1: y), tangent."""
    w = np.asarray(w, np.float64)
    mask = np.asarray(mask, bool)
    x_mm, y_mm = np.asarray(x_mm, np.float64), np.asarray(y_mm, np.float64)
    if w.ndim != 3 or w.shape[2] != 2:
        raise ValueError(f"w must be (M, N, 2), got shape {w.shape}")
    if mask.shape != w.shape[:2] or x_mm.shape != (w.shape[1],) or y_mm.shape != (w.shape[0],):
        raise ValueError(f"mask {mask.shape}, x_mm {x_mm.shape}, y_mm {y_mm.shape} do not "
                         f"match w {w.shape}")
    xx, yy = np.meshgrid(x_mm, y_mm)
    ok = mask & np.all(np.isfinite(w), axis=2)
    px, py = xx[ok], yy[ok]
    n = px.size
    return np.concatenate([
        np.stack([px, py, np.zeros(n), w[ok][:, 0]], axis=1),
        np.stack([px, py, np.ones(n), w[ok][:, 1]], axis=1)])


def bin_crossings(deflection_map: np.ndarray, max_angle_deg: float, x_mm: np.ndarray,
                  y_mm: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Where the beams' mean tangent crosses a detector bin edge: exact field samples.

    A beam much narrower in angle than a detector bin puts nearly all its power in one
    bin, so its centroid (:func:`beam_moments`) is the bin's centre — a staircase whose
    least-squares slope is biased by the quantisation. Where the beam crosses the edge
    between bins ``k`` and ``k+1`` its tangent *is* the edge's, known exactly: along a
    row the fraction ``F_k`` of the beam's x-marginal in bins ≤ k goes from one side to
    the other, and the position where it passes ½ (linear interpolation between the two
    samples either side) is where the beam's median ray meets the edge. Rows give the
    x-tangent's crossings, columns the y-tangent's.

    Parameters
    ----------
    deflection_map : ndarray of shape (M, N, J, K)
        Counts per bin, bins uniform in tan α over ±tan(max_angle), J along the
        y-tangent, K along the x-tangent.
    max_angle_deg : float
        The detector's half range (degrees), in (0, 90).
    x_mm, y_mm : ndarray of shape (N,), (M,)
    mask : ndarray of bool, shape (M, N)
        Samples that may be used; a crossing needs both its samples in it.

    Returns
    -------
    ndarray of shape (P, 4), float64
        One row per crossing: x (mm), y (mm), component (0 = x-tangent, 1 = y-tangent),
        tangent (the edge).

    Raises
    ------
    ValueError
        For shapes that disagree or a range outside (0, 90) degrees.
    """
    dm = np.asarray(deflection_map)
    mask = np.asarray(mask, bool)
    if dm.ndim != 4 or mask.shape != dm.shape[:2]:
        raise ValueError(f"deflection_map (M, N, J, K) and mask (M, N) needed, got "
                         f"{dm.shape} and {mask.shape}")
    if not 0.0 < max_angle_deg < 90.0:
        raise ValueError(f"max_angle_deg must lie in (0, 90), got {max_angle_deg}")
    x_mm, y_mm = np.asarray(x_mm, np.float64), np.asarray(y_mm, np.float64)
    _, _, nj, nk = dm.shape
    t = math.tan(math.radians(max_angle_deg))
    out = []
    for comp, marg, nb in ((0, dm.sum(axis=2, dtype=np.float64), nk),
                           (1, dm.sum(axis=3, dtype=np.float64), nj)):
        tot = marg.sum(axis=2)
        good = mask & (tot > 0)
        cum = np.cumsum(marg, axis=2)[..., :-1] / np.where(tot > 0, tot, 1.0)[..., None]
        edges = -t + (np.arange(1, nb)) * 2 * t / nb
        if comp == 1:  # walk along columns: put the walking axis last-but-one as rows
            cum, good = np.swapaxes(cum, 0, 1), good.T
            along, across = y_mm, x_mm
        else:
            along, across = x_mm, y_mm
        a, b = cum[:, :-1, :] - 0.5, cum[:, 1:, :] - 0.5  # (rows, steps, edges)
        pair = (good[:, :-1] & good[:, 1:])[..., None] & (a * b < 0)
        r, s, e = np.nonzero(pair)
        frac = a[r, s, e] / (a[r, s, e] - b[r, s, e])
        pos = along[s] + frac * (along[s + 1] - along[s])
        other = across[r]
        xs, ys = (pos, other) if comp == 0 else (other, pos)
        out.append(np.stack([xs, ys, np.full(xs.size, comp), edges[e]], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 4))


def _segment_inverse(frac: np.ndarray) -> np.ndarray:
    """u ∈ [−1, 1] where the share of a uniform disk beyond the chord at u·radius is ``frac``."""
    u = np.linspace(1.0, -1.0, 2001)
    share = (np.arccos(u) - u * np.sqrt(1.0 - u * u)) / math.pi  # 0 → 1 as u goes 1 → −1
    return np.interp(frac, share, u)


def beam_edge_samples(deflection_map: np.ndarray, max_angle_deg: float, x_mm: np.ndarray,
                      y_mm: np.ndarray, mask: np.ndarray, beam_diameter_mm: float,
                      power_per_mm: float, *, margin: float = 0.5 / 16) -> np.ndarray:
    """The mean tangent of each beam that a bin edge splits, from how it splits it.

    A collimated beam of radius ``a`` (uniform disk) through a lens of local power ``P``
    leaves with its rays' tangents spread linearly across it, ``t(ξ) = t₀ − P ξ``. Where
    a bin edge ``e`` cuts that spread, the share ``F`` of the beam's power on the edge's
    low side is the disk's share beyond the chord ``ξ = (t₀ − e) / P``, so
    ``t₀ = e + |P| a u(F)`` with ``u`` the inverse of the circular-segment share — an
    exact sample of the field at the beam's own position, where the beam's centroid
    would only give the bin's centre. ``P`` needs to be known roughly (from a first fit
    on :func:`bin_crossings`): the correction is at most ``|P| a``.

    Parameters
    ----------
    deflection_map : ndarray of shape (M, N, J, K)
    max_angle_deg : float
        The detector's half range (degrees), in (0, 90).
    x_mm, y_mm : ndarray of shape (N,), (M,)
    mask : ndarray of bool, shape (M, N)
    beam_diameter_mm : float
        The scanning beam's diameter, > 0.
    power_per_mm : float
        The lens's power 1/f (1/mm), roughly; its sign does not matter.
    margin : float
        Shares within ``margin`` of 0 or 1 are not split beams (half a ray of 16).

    Returns
    -------
    ndarray of shape (P, 4), float64
        x, y (mm), component (0: x, 1: y), tangent — as :func:`bin_crossings`.
    """
    dm = np.asarray(deflection_map)
    mask = np.asarray(mask, bool)
    if dm.ndim != 4 or mask.shape != dm.shape[:2]:
        raise ValueError(f"deflection_map (M, N, J, K) and mask (M, N) needed, got "
                         f"{dm.shape} and {mask.shape}")
    if not 0.0 < max_angle_deg < 90.0 or not beam_diameter_mm > 0:
        raise ValueError("max_angle_deg must lie in (0, 90) and beam_diameter_mm be > 0")
    _, _, nj, nk = dm.shape
    t = math.tan(math.radians(max_angle_deg))
    xx, yy = np.meshgrid(np.asarray(x_mm, np.float64), np.asarray(y_mm, np.float64))
    reach = abs(power_per_mm) * beam_diameter_mm / 2
    out = []
    for comp, marg, nb in ((0, dm.sum(axis=2, dtype=np.float64), nk),
                           (1, dm.sum(axis=3, dtype=np.float64), nj)):
        tot = marg.sum(axis=2)
        cum = np.cumsum(marg, axis=2)[..., :-1] / np.where(tot > 0, tot, 1.0)[..., None]
        edges = -t + np.arange(1, nb) * 2 * t / nb
        split = (mask & (tot > 0))[..., None] & (cum > margin) & (cum < 1 - margin)
        m, n, e = np.nonzero(split)
        t0 = edges[e] + reach * _segment_inverse(cum[m, n, e])
        out.append(np.stack([xx[m, n], yy[m, n], np.full(m.size, comp), t0], axis=1))
    return np.concatenate(out)

def beam_scatter(deflection_map: np.ndarray) -> np.ndarray:
    """Share of each beam's power outside its brightest 2×2 block of bins.

    A collimated beam narrower in angle than a bin lands in one bin, or in two or four
    where a bin edge splits it: its share outside the brightest 2×2 block is 0. A
    scatterer (a bubble, a scratch's rough strip) fans rays over many bins.

    Parameters
    ----------
    deflection_map : ndarray of shape (M, N, J, K)

    Returns
    -------
    ndarray of shape (M, N), float32
        In [0, 1]; NaN where no power arrived.
    """
    dm = np.asarray(deflection_map, np.float64)
    if dm.ndim != 4:
        raise ValueError(f"deflection_map must be (M, N, J, K), got shape {dm.shape}")
    tot = dm.sum(axis=(2, 3))
    pad = np.pad(dm, ((0, 0), (0, 0), (0, 1), (0, 1)))
    block = pad[..., :-1, :-1] + pad[..., 1:, :-1] + pad[..., :-1, 1:] + pad[..., 1:, 1:]
    best = block.max(axis=(2, 3))
    out = np.where(tot > 0, 1.0 - best / np.where(tot > 0, tot, 1.0), np.nan)
    return out.astype(np.float32)


def misdirected(deflection_map: np.ndarray, max_angle_deg: float, expected: np.ndarray,
                tolerance: float) -> np.ndarray:
    """Share of each beam's power in bins farther than ``tolerance`` from its expected tangent.

    Parameters
    ----------
    deflection_map : ndarray of shape (M, N, J, K)
    max_angle_deg : float
        The detector's half range (degrees), in (0, 90).
    expected : ndarray of shape (M, N, 2)
        The tangent (x, y) each beam should have (a fitted lens field).
    tolerance : float
        Tangent distance (per axis) from a bin's range within which power counts as
        where expected (the beam's own spread and the fit's error).

    Returns
    -------
    ndarray of shape (M, N), float32
        In [0, 1]; NaN where no power arrived. A shape defect bends the beam away.
    """
    dm = np.asarray(deflection_map, np.float64)
    _, _, nj, nk = dm.shape
    t = math.tan(math.radians(max_angle_deg))
    ey, ex = (np.linspace(-t, t, nb + 1) for nb in (nj, nk))
    ex_ = np.asarray(expected, np.float64)
    okx = ((ex[None, None, 1:] >= ex_[..., 0:1] - tolerance)
           & (ex[None, None, :-1] <= ex_[..., 0:1] + tolerance))  # (M, N, K)
    oky = ((ey[None, None, 1:] >= ex_[..., 1:2] - tolerance)
           & (ey[None, None, :-1] <= ex_[..., 1:2] + tolerance))  # (M, N, J)
    inside = np.einsum("mnjk,mnj,mnk->mn", dm, oky.astype(np.float64), okx.astype(np.float64))
    tot = dm.sum(axis=(2, 3))
    out = np.where(tot > 0, 1.0 - inside / np.where(tot > 0, tot, 1.0), np.nan)
    return out.astype(np.float32)

def fit_lens(
    w: np.ndarray,
    x_mm: np.ndarray,
    y_mm: np.ndarray,
    mask: np.ndarray,
    *,
    centre_mm: tuple[float, float] | None = None,
    degree: int = 5,
    cutoff: float = 4.685,
    max_iter: int = 20,
) -> LensFit:
    """Robust least-squares fit of Eq. (1) plus aberration terms to a mean-deflection field.

    Parameters
    ----------
    w : ndarray of shape (M, N, 2)
        Exit tangents (x, y) per sample (the PSD means, or :func:`beam_moments`).
    x_mm, y_mm : ndarray of shape (N,), (M,)
        Sample coordinates (entry position of each beam).
    mask : ndarray of bool, shape (M, N)
        Samples that may enter the fit (the lens less its rim and any known defect).
    centre_mm : (float, float), optional
        The mechanical centre; default the centroid of ``mask``.
    degree : int
        Polynomial degree per tangent component, 1..7 (5: power, spherical aberration to
        fifth order, coma and astigmatism of a tilted lens).
    cutoff : float
        Tukey biweight cut-off in robust σ (1.4826 · MAD of the residuals).
    max_iter : int
        Reweighting rounds at most (stops earlier when the weights settle).

    Returns
    -------
    LensFit

    Raises
    ------
    ValueError
        Shapes that disagree, a degree outside 1..7, or fewer samples than 4× the
        parameters (nothing to fit).
    """
    pts = _points_from_grid(w, x_mm, y_mm, mask)
    if centre_mm is None and pts.size:
        centre_mm = (float(pts[:, 0].mean()), float(pts[:, 1].mean()))
    return fit_lens_points(pts, centre_mm=centre_mm, degree=degree, cutoff=cutoff,
                           max_iter=max_iter)


def fit_lens_points(
    points: np.ndarray,
    *,
    centre_mm: tuple[float, float] | None = None,
    degree: int = 5,
    cutoff: float = 4.685,
    max_iter: int = 20,
    curl_free: bool = False,
) -> LensFit:
    """:func:`fit_lens` on scattered samples of either tangent component.

    Parameters
    ----------
    points : ndarray of shape (P, 4)
        x (mm), y (mm), component (0: x-tangent, 1: y-tangent), tangent — the rows of
        :func:`bin_crossings` or of a grid.
    centre_mm, degree, cutoff, max_iter
        As :func:`fit_lens` (default centre: the points' centroid).
    curl_free : bool
        Fit the field as the gradient of one polynomial potential (the exit tangents of a
        thin element are the gradient of its optical path): half the parameters, and each
        component's samples constrain the other's — for samples on few lines (the split
        beams of a deflection map lie along the bin edges).

    Returns
    -------
    LensFit
        With the 1σ uncertainties of the weighted least squares (residual variance ×
        the inverse normal matrix), propagated to f and the decentration.

    Raises
    ------
    ValueError
        A degree outside 1..7, or fewer points per component than 4× the terms.
    """
    pts = np.asarray(points, np.float64)
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise ValueError(f"points must be (P, 4), got shape {pts.shape}")
    if not 1 <= degree <= 7:
        raise ValueError(f"degree must be in 1..7, got {degree}")
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    comp = pts[:, 2].astype(int)
    n_terms = (degree + 1) * (degree + 2) // 2
    for c in (0, 1):
        if np.count_nonzero(comp == c) < 4 * n_terms:
            raise ValueError(f"a degree-{degree} lens fit needs at least {4 * n_terms} samples "
                             f"of each tangent component, got {np.count_nonzero(comp == c)} "
                             f"of {'xy'[c]}")
    if centre_mm is None:
        centre_mm = (float(pts[:, 0].mean()), float(pts[:, 1].mean()))
    cx, cy = float(centre_mm[0]), float(centre_mm[1])
    du, dv = pts[:, 0] - cx, pts[:, 1] - cy
    radius = float(np.sqrt(np.max(du * du + dv * dv))) or 1.0
    terms = _terms(du / radius, dv / radius, degree)
    a = np.zeros((len(pts), 2 * n_terms))
    a[comp == 0, :n_terms] = terms[comp == 0]
    a[comp == 1, n_terms:] = terms[comp == 1]
    lmat = _gradient_map(degree) if curl_free else np.eye(2 * n_terms)
    a = a @ lmat
    t = pts[:, 3]
    wt = np.ones(len(t))
    beta = np.zeros(lmat.shape[1])
    for _ in range(max_iter):
        sw = np.sqrt(wt)
        beta = np.linalg.lstsq(a * sw[:, None], t * sw, rcond=None)[0]
        res = np.abs(t - a @ beta)
        scale = 1.4826 * float(np.median(res[wt > 0])) if np.any(wt > 0) else 0.0
        if scale <= 0:
            break
        z = np.clip(res / (cutoff * scale), 0, 1)
        new = (1 - z * z) ** 2
        done = np.max(np.abs(new - wt)) < 1e-4
        wt = new
        if done:
            break
    res = t - a @ beta
    used = wt > 0
    dof = max(float(wt.sum()) - lmat.shape[1], 1.0)
    s2 = float(np.sum(wt * res * res)) / dof
    try:
        cov = lmat @ (s2 * np.linalg.inv((a * wt[:, None]).T @ a)) @ lmat.T
    except np.linalg.LinAlgError:
        cov = np.full((2 * n_terms, 2 * n_terms), np.nan)
    beta = lmat @ beta
    coef = beta.reshape(2, n_terms)
    kmat = -np.array([[coef[0, 1], coef[0, 2]], [coef[1, 1], coef[1, 2]]]) / radius
    p = coef[:, 0]
    mean_power = 0.5 * float(np.trace(kmat))
    # P̄ = −(β_x,u + β_y,v) / (2R): its variance from the two coefficients' covariance.
    g = np.zeros(2 * n_terms)
    g[1], g[n_terms + 2] = -0.5 / radius, -0.5 / radius
    sigma_power = math.sqrt(max(float(g @ cov @ g), 0.0))
    eig = np.linalg.eigvalsh(0.5 * (kmat + kmat.T))
    try:
        dec = np.linalg.solve(kmat, p)
    except np.linalg.LinAlgError:
        dec = np.array([np.nan, np.nan])
    focal = 1.0 / mean_power if mean_power != 0 else float("inf")
    # decentration ≈ f·p: its σ is dominated by that of the prism terms
    sig_dec = (abs(focal) * float(np.sqrt(max(cov[0, 0], 0.0))),
               abs(focal) * float(np.sqrt(max(cov[n_terms, n_terms], 0.0))))
    rms = float(np.sqrt(np.mean(res[used] ** 2))) * 1e3 if used.any() else float("nan")
    return LensFit(
        focal_mm=focal, power_dpt=1e3 * mean_power, astigmatism_dpt=1e3 * float(eig[1] - eig[0]),
        centre_mm=(cx, cy), decenter_mm=(float(dec[0]), float(dec[1])),
        prism=(float(p[0]), float(p[1])),
        tilt_deg=(math.degrees(math.atan(p[0])), math.degrees(math.atan(p[1]))),
        residual_rms_mrad=rms, n_used=int(used.sum()), power_matrix=kmat, coefficients=coef,
        radius_mm=radius, degree=degree,
        focal_sigma_mm=focal * focal * sigma_power if math.isfinite(focal) else float("nan"),
        decenter_sigma_mm=sig_dec)


def power_map(w: np.ndarray, x_mm: np.ndarray, y_mm: np.ndarray,
              fit: LensFit | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Spatially resolved power and the fit's residual.

    Parameters
    ----------
    w : ndarray of shape (M, N, 2)
        Exit tangents (x, y).
    x_mm, y_mm : ndarray of shape (N,), (M,)
    fit : LensFit, optional
        The field's fit; without it the residual is NaN.

    Returns
    -------
    power_dpt : ndarray of shape (M, N), float32
        Local power −½ ∇·w (the divergence of the tangent field, central differences)
        in dioptres: a perfect lens shows 1000/f everywhere near its axis.
    residual_mrad : ndarray of shape (M, N), float32
        Length of ``w`` − the fitted field, in mrad of tangent.
    """
    w = np.asarray(w, np.float64)
    if w.ndim != 3 or w.shape[2] != 2:
        raise ValueError(f"w must be (M, N, 2), got shape {w.shape}")
    div = (np.gradient(w[..., 0], np.asarray(x_mm, np.float64), axis=1)
           + np.gradient(w[..., 1], np.asarray(y_mm, np.float64), axis=0))
    power = (-0.5e3 * div).astype(np.float32)
    if fit is None:
        return power, np.full(w.shape[:2], np.nan, np.float32)
    xx, yy = np.meshgrid(x_mm, y_mm)
    res = np.hypot(*np.moveaxis(w - fit.evaluate(xx, yy), -1, 0)) * 1e3
    return power, res.astype(np.float32)


def thick_lens_efl(front_radius_mm: float | None, back_radius_mm: float | None,
                   thickness_mm: float, ior: float) -> float:
    """Paraxial effective focal length of a singlet in air (lensmaker's thick-lens formula).

    ``1/f = (n − 1) [1/R₁ − 1/R₂ + (n − 1) d / (n R₁ R₂)]`` with the catalogue sign
    convention (a radius is positive when its centre lies beyond the surface, seen from
    the light; ``None`` = flat). Returns ``inf`` for a lens without power.
    """
    c1 = 0.0 if front_radius_mm is None else 1.0 / front_radius_mm
    c2 = 0.0 if back_radius_mm is None else 1.0 / back_radius_mm
    power = (ior - 1.0) * (c1 - c2 + (ior - 1.0) * thickness_mm * c1 * c2 / ior)
    return 1.0 / power if power != 0 else math.inf

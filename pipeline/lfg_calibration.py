"""Light-field-generator calibration: central pixels per microlens and f_LF (thesis 3.2).

Alg. 3.1, Fig. 3.4 and Eq. 3.6.

A telecentric camera looking along the microlenses' axes sees, through every
microlens, only the display pixel that sits at the lens's focal point: its
light leaves the lens parallel to the axis. Decoding a Gray-coded series
(:func:`pipeline.multiplex.decode_coded_series`) therefore gives, for every
camera pixel inside a microlens aperture, the coordinates ``(u, v)`` of that
lens's *central pixel* (Alg. 3.1).

Assigning the decoded pixels to microlenses (Fig. 3.4) needs the lens grid in
the camera image. The design choice here: instead of assuming the camera and
the generator are aligned, fit the affine map from the camera's world
coordinates (mm) to display coordinates (pixels) to all decoded pixels. Inside
one lens the camera pixels decode (nearly) the same central pixel, so the
residual is a zero-mean sawtooth and the least-squares fit is unbiased; the fit
absorbs the camera magnification, the offset and a rotation of the camera. The
camera pixels are then mapped into the display frame and divided into square
cells of one lens pitch along the lens lattice (whose rotation against the
display is estimated from the central pixels, Fig. 3.4). When a cell
holds several central pixels the one seen over the largest part of the lens
aperture is kept (the brightest in the cell's image); the thesis picks one of
the brightest at random, here ties go to the candidate nearest the lens centre
so that the calibration is reproducible. Cells without any are reported
unusable and ``f_lf`` rejects requests for them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline._validate import as_code_maps

__all__ = ["LfgCalibration", "assign_central_pixels", "f_lf", "fit_world_to_display"]


@dataclass(frozen=True, eq=False)
class LfgCalibration:
    """The result of the calibration: one central pixel per usable microlens.

    Attributes
    ----------
    central_pixels : ndarray of int32, shape (rows, cols, 2)
        ``[v, u]`` display coordinates of each lens's central pixel; ``-1`` where
        the lens is unusable.
    usable : ndarray of bool, shape (rows, cols)
    candidates : ndarray of int32, shape (rows, cols)
        How many distinct central pixels were decoded in the lens's cell (Fig. 3.4).
    world_to_display : ndarray of float64, shape (2, 3)
        Affine map ``[u, v] = A @ [x_mm, y_mm, 1]`` from the camera's world
        coordinates to display pixel coordinates.
    lens_rotation_deg : float
        In-plane rotation of the lens array against the display.
    lattice_phase : (float, float)
        Offset of the array from its design position (centred on the display),
        in lens pitches along the array's columns and rows.
    lens_pitch_px : float
        Lens pitch in display pixels.
    f_ml_mm : float
        Focal length of the microlenses.
    display_shape : (int, int)
        ``(V, U)``.
    """

    central_pixels: np.ndarray
    usable: np.ndarray
    candidates: np.ndarray
    world_to_display: np.ndarray
    lens_rotation_deg: float
    lattice_phase: tuple[float, float]
    lens_pitch_px: float
    f_ml_mm: float
    display_shape: tuple[int, int]
    extra: dict = field(default_factory=dict)

    @property
    def lens_grid(self) -> tuple[int, int]:
        """``(rows, cols)`` of the microlens array."""
        return (int(self.usable.shape[0]), int(self.usable.shape[1]))

    @property
    def usable_fraction(self) -> float:
        """Fraction of the microlenses with a central pixel."""
        return float(self.usable.mean()) if self.usable.size else 0.0

    @property
    def unusable_lenses(self) -> list[tuple[int, int]]:
        """``(row, col)`` of every microlens without a central pixel."""
        return [(int(r), int(c)) for r, c in np.argwhere(~self.usable)]

    @property
    def lattice(self) -> _Lattice:
        return _Lattice(
            self.lens_pitch_px,
            self.lens_grid,
            (int(self.display_shape[0]), int(self.display_shape[1])),
            float(self.lens_rotation_deg),
            (float(self.lattice_phase[0]), float(self.lattice_phase[1])),
        )

    def lens_centers_px(self) -> np.ndarray:
        """Display coordinates ``[v, u]`` of every lens centre, shape (rows, cols, 2)."""
        rr, cc = np.mgrid[0 : self.lens_grid[0], 0 : self.lens_grid[1]]
        cu, cv = self.lattice.centre(cc, rr)
        return np.stack([cv, cu], axis=-1)

    @property
    def display_pixel_mm(self) -> float:
        """Display pixel size implied by the fitted map (mm per display pixel)."""
        a = self.world_to_display[:, :2]
        return float(1.0 / np.sqrt(abs(np.linalg.det(a))))

    def to_dict(self) -> dict:
        """JSON-ready form (stored with the station configuration)."""
        return {
            "central_pixels": self.central_pixels.tolist(),
            "usable": self.usable.astype(int).tolist(),
            "candidates": self.candidates.tolist(),
            "world_to_display": self.world_to_display.tolist(),
            "lens_rotation_deg": float(self.lens_rotation_deg),
            "lattice_phase": [float(v) for v in self.lattice_phase],
            "lens_pitch_px": float(self.lens_pitch_px),
            "f_ml_mm": float(self.f_ml_mm),
            "display_shape": [int(v) for v in self.display_shape],
            "extra": dict(self.extra),
        }

    @classmethod
    def from_dict(cls, data: dict) -> LfgCalibration:
        """Inverse of :meth:`to_dict`; raises ``ValueError`` on inconsistent data."""
        try:
            cp = np.asarray(data["central_pixels"], dtype=np.int32)
            usable = np.asarray(data["usable"], dtype=bool)
            cand = np.asarray(data["candidates"], dtype=np.int32)
            a = np.asarray(data["world_to_display"], dtype=np.float64)
            rot = float(data["lens_rotation_deg"])
            phase = tuple(float(v) for v in data["lattice_phase"])
            pitch = float(data["lens_pitch_px"])
            f_ml = float(data["f_ml_mm"])
            shape = tuple(int(v) for v in data["display_shape"])
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not an LFG calibration record: {exc}") from exc
        if cp.ndim != 3 or cp.shape[:2] != usable.shape or cp.shape[2] != 2:
            raise ValueError(
                f"central_pixels shape {cp.shape} does not match usable {usable.shape}"
            )
        if a.shape != (2, 3) or len(phase) != 2 or len(shape) != 2:
            raise ValueError("world_to_display must be 2x3, lattice_phase and display_shape pairs")
        return cls(
            cp, usable, cand, a, rot, phase, pitch, f_ml, shape, dict(data.get("extra", {}))
        )


def fit_world_to_display(
    u: np.ndarray,
    v: np.ndarray,
    valid: np.ndarray,
    x_mm: np.ndarray,
    y_mm: np.ndarray,
    *,
    outlier_px: float | None = None,
) -> np.ndarray:
    """Least-squares affine map from camera world coordinates to decoded display coordinates.

    Parameters
    ----------
    u, v : ndarray of int, shape (H, W)
        Decoded display column and row per camera pixel.
    valid : ndarray of bool, shape (H, W)
    x_mm : ndarray, shape (W,)
    y_mm : ndarray, shape (H,)
    outlier_px : float, optional
        After a first fit, pixels whose residual exceeds this are dropped and
        the map refitted (mis-decoded pixels, crosstalk). Typically one lens pitch.

    Returns
    -------
    ndarray of float64, shape (2, 3)
        ``[u, v] ≈ A @ [x, y, 1]``.
    """
    u, v, valid = _check_codes(u, v, valid)
    x_mm, y_mm = _check_axes(x_mm, y_mm, valid.shape)
    rows, cols = np.nonzero(valid)
    if rows.size < 3:
        raise ValueError(
            f"only {rows.size} camera pixels decoded a display coordinate; need >= 3 to fit the "
            "camera-to-display map (is the generator on and in the camera's field?)"
        )
    design = np.column_stack([x_mm[cols], y_mm[rows], np.ones(rows.size)])
    target = np.column_stack([u[rows, cols], v[rows, cols]]).astype(np.float64)
    coef, *_ = np.linalg.lstsq(design, target, rcond=None)
    if outlier_px is not None:
        resid = np.linalg.norm(design @ coef - target, axis=1)
        good = resid <= outlier_px
        if 3 <= good.sum() < good.size:
            coef, *_ = np.linalg.lstsq(design[good], target[good], rcond=None)
    if abs(np.linalg.det(coef[:2].T)) < 1e-12:
        raise ValueError("decoded coordinates are degenerate (all on one line); cannot calibrate")
    return coef.T.copy()


def assign_central_pixels(
    u: np.ndarray,
    v: np.ndarray,
    valid: np.ndarray,
    x_mm: np.ndarray,
    y_mm: np.ndarray,
    *,
    lens_grid: tuple[int, int],
    lens_pitch_px: float,
    f_ml_mm: float,
    display_shape: tuple[int, int],
    weight: np.ndarray | None = None,
    rotation_deg: float | None = None,
    max_rotation_deg: float = 5.0,
) -> LfgCalibration:
    """Assign decoded central pixels to microlenses by grid cells (Fig. 3.4).

    Parameters
    ----------
    u, v : ndarray of int, shape (H, W)
        Display column and row decoded per camera pixel (Alg. 3.1 with the
        telecentric camera and no deflecting part in the field).
    valid : ndarray of bool, shape (H, W)
    x_mm : ndarray, shape (W,)
        World x of each camera column.
    y_mm : ndarray, shape (H,)
        World y of each camera row.
    lens_grid : (rows, cols)
        Microlens array size.
    lens_pitch_px : float
        Lens pitch in display pixels (may be non-integer: that is why some lenses
        have several or no central pixels).
    f_ml_mm : float
        Microlens focal length (for :func:`f_lf`).
    display_shape : (V, U)
    weight : ndarray of shape (H, W), optional
        Weight per camera pixel; among several central pixels of one cell the one
        with the largest summed weight wins. The default counts pixels: the area
        of the lens aperture that shows each candidate. Where the focal point
        lies near a display-pixel border a (slightly defocused) lenslet shows one
        pixel on one part of its aperture and the neighbour on the rest, split
        in proportion to where the focal point lies, so the area vote picks the
        pixel that holds it; weighting by brightness biases that split (the
        pixels along the split are mixed and dimmer).
    rotation_deg : float, optional
        In-plane rotation of the lens array against the display, when known;
        estimated from the central pixels otherwise (they lie on the lens lattice).
    max_rotation_deg : float
        Search range of the estimate.
    Returns
    -------
    LfgCalibration

    Notes
    -----
    Lens ``(r, c)`` is numbered as designed: the array is centred on the display
    and lens ``(0, 0)`` is the top-left one. The lattice phase found in the data
    corrects a small offset of the array (less than half a pitch).
    """
    u, v, valid = _check_codes(u, v, valid)
    x_mm, y_mm = _check_axes(x_mm, y_mm, valid.shape)
    n_rows, n_cols = (int(lens_grid[0]), int(lens_grid[1]))
    if n_rows < 1 or n_cols < 1:
        raise ValueError(f"lens_grid must be positive, got {lens_grid}")
    if not np.isfinite(lens_pitch_px) or lens_pitch_px < 1:
        raise ValueError(f"lens_pitch_px must be >= 1 display pixel, got {lens_pitch_px}")
    if not np.isfinite(f_ml_mm) or f_ml_mm <= 0:
        raise ValueError(f"f_ml_mm must be positive, got {f_ml_mm}")
    n_v, n_u = (int(display_shape[0]), int(display_shape[1]))
    if weight is None:
        w = np.ones(valid.shape, dtype=np.float64)
    else:
        w = np.asarray(weight, dtype=np.float64)
        if w.shape != valid.shape:
            raise ValueError(f"weight must have shape {valid.shape}, got {w.shape}")
    pitch = float(lens_pitch_px)
    affine = fit_world_to_display(u, v, valid, x_mm, y_mm, outlier_px=pitch)
    rows, cols = np.nonzero(valid)
    cu = u[rows, cols].astype(np.int64)
    cv = v[rows, cols].astype(np.int64)
    wt_all = w[rows, cols]
    lattice = _Lattice(pitch, (n_rows, n_cols), (n_v, n_u), 0.0, (0.0, 0.0))
    # Each lens contributes its central pixel once to the lattice estimate, so
    # big apertures do not outweigh small ones.
    codes, first = np.unique(cv * n_u + cu, return_index=True)
    pu_c, pv_c = (codes % n_u).astype(np.float64), (codes // n_u).astype(np.float64)
    if rotation_deg is None:
        rotation_deg = lattice.estimate_rotation(pu_c, pv_c, max_rotation_deg)
    lattice = lattice.with_rotation(float(rotation_deg))
    lattice = lattice.with_phase(lattice.estimate_phase(pu_c, pv_c))
    # Where each camera pixel looks on the display, then its lens cell.
    du = affine[0, 0] * x_mm[cols] + affine[0, 1] * y_mm[rows] + affine[0, 2]
    dv = affine[1, 0] * x_mm[cols] + affine[1, 1] * y_mm[rows] + affine[1, 2]
    lens_c, lens_r = lattice.cell(du, dv)
    inside = (lens_c >= 0) & (lens_c < n_cols) & (lens_r >= 0) & (lens_r < n_rows)
    lens_id = lens_r[inside] * n_cols + lens_c[inside]
    code = cv[inside] * n_u + cu[inside]
    wt = wt_all[inside]
    central = np.full((n_rows, n_cols, 2), -1, dtype=np.int32)
    candidates = np.zeros((n_rows, n_cols), dtype=np.int32)
    if lens_id.size:
        # Sum the weight of every (lens, code) pair, then keep per lens the code
        # with the largest weight (ties: nearest the lens centre).
        pair = lens_id * (n_u * n_v) + code
        uniq, inv = np.unique(pair, return_inverse=True)
        pw = np.bincount(inv, weights=wt)
        p_lens = uniq // (n_u * n_v)
        p_code = uniq % (n_u * n_v)
        p_u, p_v = p_code % n_u, p_code // n_u
        lcu, lcv = lattice.centre(p_lens % n_cols, p_lens // n_cols)
        dist = np.hypot(p_u - lcu, p_v - lcv)
        order = np.lexsort((dist, -pw, p_lens))
        first = np.ones(order.size, dtype=bool)
        first[1:] = p_lens[order][1:] != p_lens[order][:-1]
        best = order[first]
        central.reshape(-1, 2)[p_lens[best]] = np.column_stack([p_v[best], p_u[best]])
        candidates.reshape(-1)[:] = np.bincount(p_lens, minlength=n_rows * n_cols)
    usable = central[..., 0] >= 0
    return LfgCalibration(
        central_pixels=central,
        usable=usable,
        candidates=candidates,
        world_to_display=affine,
        lens_rotation_deg=lattice.rotation_deg,
        lattice_phase=lattice.phase,
        lens_pitch_px=pitch,
        f_ml_mm=float(f_ml_mm),
        display_shape=(n_v, n_u),
    )


def f_lf(
    calibration: LfgCalibration,
    x_mm: np.ndarray,
    y_mm: np.ndarray,
    theta_deg: np.ndarray,
    phi_deg: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Display pixel for requested rays ``(x, y, θ, φ)`` (Eq. 3.6).

    ``f_LF = ũ_(x,y) + Δu_(θ,φ)``: the central pixel of the microlens at
    ``(x, y)`` plus the offset that tilts its beam. A pixel displaced by ``δ``
    (mm, in the display plane) from the lens axis sends its beam through the lens
    centre, i.e. with direction tangent ``-δ / f_ML`` (Eq. 3.1 with its sign).

    Parameters
    ----------
    calibration : LfgCalibration
    x_mm, y_mm : array_like, broadcastable
        Ray origins in the camera's world frame (the generator plane).
    theta_deg, phi_deg : array_like, broadcastable
        Ray direction: ``tan θ = dx/dz``, ``tan φ = dy/dz``.

    Returns
    -------
    pixels : ndarray of int32, shape (..., 2)
        ``[v, u]``; ``-1`` where the request is discarded.
    ok : ndarray of bool, shape (...)
        The lens exists and is usable, and the pixel lies inside the display and
        under the same lens (larger angles would use a neighbour's lens:
        crosstalk, 3.4).
    """
    x, y, th, ph = np.broadcast_arrays(
        np.asarray(x_mm, dtype=np.float64),
        np.asarray(y_mm, dtype=np.float64),
        np.asarray(theta_deg, dtype=np.float64),
        np.asarray(phi_deg, dtype=np.float64),
    )
    if np.any(np.abs(th) >= 90) or np.any(np.abs(ph) >= 90):
        raise ValueError("theta_deg and phi_deg must lie in (-90, 90)")
    a = calibration.world_to_display
    n_rows, n_cols = calibration.lens_grid
    n_v, n_u = calibration.display_shape
    lattice = calibration.lattice
    du = a[0, 0] * x + a[0, 1] * y + a[0, 2]
    dv = a[1, 0] * x + a[1, 1] * y + a[1, 2]
    lc, lr = lattice.cell(du, dv)
    in_grid = (lc >= 0) & (lc < n_cols) & (lr >= 0) & (lr < n_rows)
    lc_s = np.clip(lc, 0, n_cols - 1)
    lr_s = np.clip(lr, 0, n_rows - 1)
    usable = in_grid & calibration.usable[lr_s, lc_s]
    cp = calibration.central_pixels[lr_s, lc_s]
    # Displacement in world mm, mapped to display pixels by the linear part.
    dx = -calibration.f_ml_mm * np.tan(np.radians(th))
    dy = -calibration.f_ml_mm * np.tan(np.radians(ph))
    off_u = a[0, 0] * dx + a[0, 1] * dy
    off_v = a[1, 0] * dx + a[1, 1] * dy
    pu = cp[..., 1] + np.rint(off_u).astype(np.int64)
    pv = cp[..., 0] + np.rint(off_v).astype(np.int64)
    # Stay under the same lens: rotate the offset into the lens frame.
    cr, sr = np.cos(np.radians(lattice.rotation_deg)), np.sin(np.radians(lattice.rotation_deg))
    half = calibration.lens_pitch_px / 2.0
    ok = (
        usable
        & (np.abs(cr * off_u + sr * off_v) <= half)
        & (np.abs(-sr * off_u + cr * off_v) <= half)
        & (pu >= 0)
        & (pu < n_u)
        & (pv >= 0)
        & (pv < n_v)
    )
    out = np.where(ok[..., None], np.stack([pv, pu], axis=-1), -1).astype(np.int32)
    return out, ok


@dataclass(frozen=True)
class _Lattice:
    """The microlens lattice in display pixel coordinates (pixel centres at integers).

    Lens ``(r, c)`` nominally sits at ``display centre + R(θ) · P · (c + ½ - cols/2,
    r + ½ - rows/2)``; ``phase`` (in lens pitches, in (-½, ½]) is the measured
    offset of the array from that design position.
    """

    pitch: float
    grid: tuple[int, int]
    display: tuple[int, int]
    rotation_deg: float
    phase: tuple[float, float]

    def with_rotation(self, rotation_deg: float) -> _Lattice:
        return _Lattice(self.pitch, self.grid, self.display, rotation_deg, self.phase)

    def with_phase(self, phase: tuple[float, float]) -> _Lattice:
        return _Lattice(self.pitch, self.grid, self.display, self.rotation_deg, phase)

    def _lens_coords(self, du, dv, rotation_deg=None):
        th = np.radians(self.rotation_deg if rotation_deg is None else rotation_deg)
        cu = (self.display[1] - 1) / 2.0
        cv = (self.display[0] - 1) / 2.0
        qu, qv = np.asarray(du) - cu, np.asarray(dv) - cv
        su = (np.cos(th) * qu + np.sin(th) * qv) / self.pitch + self.grid[1] / 2.0 - 0.5
        sv = (-np.sin(th) * qu + np.cos(th) * qv) / self.pitch + self.grid[0] / 2.0 - 0.5
        return su, sv

    def cell(self, du, dv):
        """Integer lens (col, row) whose cell contains display position (du, dv)."""
        su, sv = self._lens_coords(du, dv)
        return (
            np.rint(su - self.phase[0]).astype(np.int64),
            np.rint(sv - self.phase[1]).astype(np.int64),
        )

    def centre(self, col, row):
        """Display position (u, v) of the centre of lens (col, row)."""
        th = np.radians(self.rotation_deg)
        au = (np.asarray(col) + self.phase[0] - self.grid[1] / 2.0 + 0.5) * self.pitch
        av = (np.asarray(row) + self.phase[1] - self.grid[0] / 2.0 + 0.5) * self.pitch
        return (
            (self.display[1] - 1) / 2.0 + np.cos(th) * au - np.sin(th) * av,
            (self.display[0] - 1) / 2.0 + np.sin(th) * au + np.cos(th) * av,
        )

    def estimate_phase(self, pu, pv) -> tuple[float, float]:
        su, sv = self._lens_coords(pu, pv)
        return (_circular_phase(su), _circular_phase(sv))

    def estimate_rotation(self, pu, pv, max_deg: float) -> float:
        """Rotation that makes the central pixels most periodic along both lens axes."""
        if max_deg <= 0:
            return 0.0

        def coherence(angles):
            scores = []
            for a in angles:
                su, sv = self._lens_coords(pu, pv, rotation_deg=a)
                scores.append(
                    abs(np.mean(np.exp(2j * np.pi * su))) + abs(np.mean(np.exp(2j * np.pi * sv)))
                )
            return np.asarray(scores)

        # The lattice stays recognisable when the rotation error times the extent
        # of the decoded area is a fraction of a pitch: a coarse grid then a fine one.
        span = max(np.ptp(pu), np.ptp(pv), self.pitch) / self.pitch
        step = np.degrees(0.2 / span)
        coarse = np.arange(-max_deg, max_deg + step / 2, step)
        best = coarse[int(np.argmax(coherence(coarse)))]
        fine = np.linspace(best - step, best + step, 201)
        return float(fine[int(np.argmax(coherence(fine)))])


def _circular_phase(s: np.ndarray) -> float:
    """Mean of ``s`` modulo 1, in (-½, ½], robust to the wrap-around."""
    z = np.mean(np.exp(2j * np.pi * np.asarray(s)))
    return float(np.angle(z) / (2.0 * np.pi))


def _check_codes(
    u: np.ndarray, v: np.ndarray, valid: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    u, v, valid = as_code_maps(u, v, valid)
    if not (np.issubdtype(u.dtype, np.integer) and np.issubdtype(v.dtype, np.integer)):
        raise ValueError("u and v must be integer display coordinates")
    valid = valid & (u >= 0) & (v >= 0)
    return u, v, valid


def _check_axes(x_mm: np.ndarray, y_mm: np.ndarray, shape: tuple[int, int]):
    x = np.asarray(x_mm, dtype=np.float64)
    y = np.asarray(y_mm, dtype=np.float64)
    if x.shape != (shape[1],) or y.shape != (shape[0],):
        raise ValueError(
            f"x_mm must have shape ({shape[1]},) and y_mm ({shape[0]},), got {x.shape}, {y.shape}"
        )
    return x, y

"""Renders of a scene: laser deflection scanner / 4f light-field camera, and camera setups.

``render_scanner`` rasters parallel beams over the field (4.4) and bins the
exit tangents on a J×K detector uniform in tan α (δ = f_L · tan α); with
``sampling="object_plane"`` it models the 4f light-field camera (4.2.2)
instead: a collimated flood whose exit rays are binned by the point where
they (virtually) cross the plane of focus. ``render_camera`` back-traces the
rays of sight of a telecentric camera through the part to one of five
emitters and returns the sparse light transport matrix T (image = T · p).

Both are deterministic and cached on disk (:mod:`sim.cache`); noise is the
simulated devices' business, never baked in here.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
import scipy.sparse as sp
from pydantic import ValidationError
from scipy import ndimage

from pipeline import cancel
from sim import _tracer
from sim import cache as _cache
from sim._compile import Compiled, compile_scene, rot_xy
from sim.scene import CameraSetup, ScannerSetup, Scene, load_scene

__all__ = ["EMITTERS", "SETUPS", "CameraRender", "DefectTruth", "ScannerRender",
           "render_camera", "render_scanner", "render_setup"]

EMITTERS = ("area", "collimated", "display", "schlieren", "lfg", "darkfield")
#: setup names of :func:`render_setup` (``station render SCENE --setup S``)
SETUPS = ("scanner", "lf4f", *EMITTERS)

Progress = Callable[[int, int], None]

# numba's fallback "workqueue" threading layer must not run parallel kernels from two
# threads at once; renders come from asyncio.to_thread, so serialise them (the kernels
# use every core anyway).
_KERNEL_LOCK = threading.Lock()


@dataclass(frozen=True, eq=False)
class DefectTruth:
    """Ground truth of one defect: its name, kind, centre (x, y) in mm and mask (M, N)."""

    name: str
    kind: str
    center_mm: tuple[float, float]
    mask: np.ndarray


@dataclass(frozen=True, eq=False)
class ScannerRender:
    """A scanner (or 4f light-field camera) render; shapes in the field docs below.

    deflection_map : float32 (M, N, J, K), fraction of the beam's power per bin
    psd : float32 (M, N, 2), intensity-weighted mean tangents (x, y); 0 where dark
    intensity : float32 (M, N), power on the detector (sum over the bins)
    x_mm, y_mm : float64 (N,), (M,), sample centres
    object_mask : bool (M, N), the beam meets the part
    truth : list of DefectTruth with (M, N) masks
    """

    deflection_map: np.ndarray
    psd: np.ndarray
    intensity: np.ndarray
    x_mm: np.ndarray
    y_mm: np.ndarray
    object_mask: np.ndarray
    truth: list[DefectTruth]
    angular: tuple[int, int]
    max_angle_deg: float
    scene_hash: str
    sampling: str = "beam"
    setup: dict[str, Any] = field(default_factory=dict)

    @property
    def tan_edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Bin edges in tan α along y (J + 1,) and x (K + 1,)."""
        t = math.tan(math.radians(self.max_angle_deg))
        J, K = self.angular
        return np.linspace(-t, t, J + 1), np.linspace(-t, t, K + 1)


@dataclass(frozen=True, eq=False)
class CameraRender:
    """A telecentric-camera render: the sparse transport matrix and truth.

    transport : scipy.sparse.csr_matrix float32 (H*W, P); image = (T @ p).reshape(H, W)
    image_shape : (H, W); emitter_shape : (rows, cols), P = rows * cols
    x_mm, y_mm : float64 (W,), (H,); object_mask : bool (H, W); truth masks (H, W)
    emitter : dict, geometry of the emitter (see ``config/scenes/README.md``)
    """

    transport: sp.csr_matrix
    image_shape: tuple[int, int]
    emitter_shape: tuple[int, int]
    x_mm: np.ndarray
    y_mm: np.ndarray
    object_mask: np.ndarray
    truth: list[DefectTruth]
    emitter: dict[str, Any]
    emitter_kind: str
    scene_hash: str
    setup: dict[str, Any] = field(default_factory=dict)

    def image(self, pattern: np.ndarray | float = 1.0) -> np.ndarray:
        """Image (H, W) float32 for an emitter pattern (rows, cols) or a scalar."""
        P = self.transport.shape[1]
        p = np.broadcast_to(np.asarray(pattern, np.float32), self.emitter_shape).reshape(P)
        return np.asarray(self.transport @ p, np.float32).reshape(self.image_shape)


# ----------------------------------------------------------------------------- helpers
def _fresnel_mode(value: bool | str) -> int:
    """Kernel code: 0 refraction only, 1 transmission loss, 2 stochastic reflection."""
    return 2 if value == "reflect" else int(bool(value))


def _short(err: ValidationError) -> str:
    return "; ".join(f"{'.'.join(map(str, e['loc'])) or 'setup'}: "
                     f"{e['msg'].removeprefix('Value error, ')}" for e in err.errors())


def _kernel_args(c: Compiled) -> tuple:
    return (c.prims, c.feats, c.media, c.terms, c.scratches, c.frame, c.bound_center,
            float(c.bound_radius), c.prim_defect)


def _centres(n: int, size: float) -> np.ndarray:
    return -size / 2 + (np.arange(n) + 0.5) * size / n


def _truth(c: Compiled, xs: np.ndarray, ys: np.ndarray, dil: float,
           object_mask: np.ndarray, touched: np.ndarray) -> list[DefectTruth]:
    """Per-defect truth masks (M, N).

    A sample belongs to a defect when one of its rays crossed the defect's boundary
    (``touched`` bits from the tracer): that is where the sensor sees it, even through
    strongly refracting parts. A defect no ray met falls back to its projection along
    the axis (sample footprints of radius ``dil``), so small defects keep a mask.
    """
    out = []
    X, Y = np.meshgrid(xs, ys)
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    offs = np.concatenate([[[0.0, 0.0]], dil * np.stack([np.cos(ang), np.sin(ang)], 1)])
    for i, v in enumerate(c.defect_volumes):
        center = np.asarray(v["center"], float)
        if v.get("sphere"):
            r = v["radius"]
            mask = np.zeros(X.shape, bool)
            near = (np.abs(X - center[0]) <= r + dil) & (np.abs(Y - center[1]) <= r + dil)
            if v["kind"] == "surface_cut" and near.any():
                # the removed region is the sphere *within the intact part*
                iy, ix = np.nonzero(near)
                pts = []
                for ox, oy in offs:
                    px, py = X[iy, ix] + ox, Y[iy, ix] + oy
                    rho2 = (px - center[0]) ** 2 + (py - center[1]) ** 2
                    half = np.sqrt(np.clip(r * r - rho2, 0, None))
                    for f in np.linspace(-0.95, 0.95, 11):
                        pts.append(np.stack([px, py, center[2] + f * half,
                                             (rho2 < r * r).astype(float)], 1))
                pts = np.concatenate(pts)
                inside = _tracer.inside_points(c.prims, c.feats, c.part_terms,
                                               np.ascontiguousarray(pts[:, :3]))
                inside &= pts[:, 3] > 0
                hitm = inside.reshape(len(offs) * 11, -1).any(0)
                mask[iy, ix] = hitm
            else:
                for ox, oy in offs:
                    mask |= (X + ox - center[0]) ** 2 + (Y + oy - center[1]) ** 2 <= r * r
        elif v["kind"] == "scratch":
            shift = c.frame[:2]
            (x0, y0), (x1, y1) = v["start"], v["end"]
            ex, ey = x1 - x0, y1 - y0
            ll = ex * ex + ey * ey
            px, py = X - shift[0] - x0, Y - shift[1] - y0
            u = np.clip((px * ex + py * ey) / ll, 0, 1) if ll > 0 else np.zeros_like(px)
            d2 = (px - u * ex) ** 2 + (py - u * ey) ** 2
            mask = (d2 <= (v["half_width"] + dil) ** 2) & object_mask
        else:  # ior_shift: the whole part
            mask = object_mask.copy()
        seen = (touched >> i) & 1 > 0
        if v["kind"] != "ior_shift" and seen.any():
            mask = seen
        elif v.get("sphere") and not mask.any() and v["kind"] != "surface_cut":
            # smaller than the sampling: mark the sample whose cell holds the centre
            n = int(np.argmin(np.abs(xs - center[0])))
            m = int(np.argmin(np.abs(ys - center[1])))
            step_x = xs[1] - xs[0] if len(xs) > 1 else np.inf
            step_y = ys[1] - ys[0] if len(ys) > 1 else np.inf
            if abs(xs[n] - center[0]) <= step_x / 2 and abs(ys[m] - center[1]) <= step_y / 2:
                mask[m, n] = True
        out.append(DefectTruth(v["name"], v["kind"], (float(center[0]), float(center[1])), mask))
    return out


def _truth_arrays(truth: list[DefectTruth], shape: tuple[int, int]) -> dict[str, np.ndarray]:
    masks = np.stack([t.mask for t in truth]) if truth else np.zeros((0, *shape), bool)
    meta = json.dumps([{"name": t.name, "kind": t.kind, "center_mm": t.center_mm}
                       for t in truth])
    return {"truth_masks": masks, "truth_meta": np.array(meta)}


#: Defects seen as one compact spot, whose truth is that spot (:func:`_compact`).
_COMPACT_KINDS = ("bubble", "absorber", "surface_cut")


def _compact(mask: np.ndarray, x_mm: np.ndarray, y_mm: np.ndarray,
             center_mm: tuple[float, float]) -> np.ndarray:
    """The compact image of a defect: of the samples whose rays met it, the connected
    region (8-connected, pieces one sample apart joined) nearest to the defect's
    projection ``center_mm`` (ties: the larger).

    Rays also meet a defect far from where the part shows it: through a tilted gob's end
    face, light runs along the part and passes its particles; after internal reflections
    in a lens. Those samples are part of the signal, but not where the defect is seen —
    nor where an operator marks it (the thesis's CNR regions frame a defect) — and a truth
    spread over them would dilute the defect's CNR and misplace its centre. The direct
    view may lie off the projection (a cylinder's refraction shows an inclusion up to a
    few mm sideways), so the region kept is the nearest, not the one at the projection.
    """
    m = np.asarray(mask, bool)
    if not m.any():
        return m
    labels, n = ndimage.label(ndimage.binary_dilation(m, np.ones((3, 3), bool)),
                              np.ones((3, 3), bool))
    if n <= 1:
        return m
    ys, xs = np.nonzero(m)
    lab = labels[ys, xs]
    d2 = (np.asarray(x_mm)[xs] - center_mm[0]) ** 2 + (np.asarray(y_mm)[ys] - center_mm[1]) ** 2
    nearest = np.full(n + 1, np.inf)
    np.minimum.at(nearest, lab, d2)
    count = np.bincount(lab, minlength=n + 1)
    best = min(range(1, n + 1), key=lambda k: (nearest[k], -count[k]))
    return m & (labels == best)


def _truth_from(arrays: dict[str, np.ndarray]) -> list[DefectTruth]:
    # Compacted on reading, so renders cached before this rule get it too.
    meta = json.loads(str(arrays["truth_meta"]))
    out = []
    for i, m in enumerate(meta):
        mask = arrays["truth_masks"][i]
        if m["kind"] in _COMPACT_KINDS:
            mask = _compact(mask, arrays["x_mm"], arrays["y_mm"], tuple(m["center_mm"]))
        out.append(DefectTruth(m["name"], m["kind"], tuple(m["center_mm"]), mask))
    return out


_Setup = TypeVar("_Setup", ScannerSetup, CameraSetup)


def _overridden(setup: _Setup, what: str, overrides: dict[str, Any]) -> _Setup:
    """The scene's ``setup`` block with the caller's overrides (those not None), validated;
    a bad value is a ValueError starting with ``what``."""
    updates = {k: v for k, v in overrides.items() if v is not None}
    try:
        return type(setup).model_validate({**setup.model_dump(), **updates})
    except ValidationError as err:
        raise ValueError(f"{what} {updates}: {_short(err)}") from None


def _cached(path: Any, cache: bool, render: Callable[[], dict[str, np.ndarray]],
            ) -> dict[str, np.ndarray]:
    """The arrays stored at ``path`` (when ``cache``), else ``render()``'s, then stored."""
    arrays = _cache.load(path) if cache else None
    if arrays is None:
        arrays = render()
        if cache:
            _cache.save(path, arrays)
    return arrays


# ----------------------------------------------------------------------------- scanner
def render_scanner(
    scene: Scene | str | dict,
    *,
    spatial: tuple[int, int] | None = None,
    angular: tuple[int, int] | None = None,
    field_mm: tuple[float, float] | None = None,
    max_angle_deg: float | None = None,
    rays_per_beam: int | None = None,
    beam_diameter_mm: float | None = None,
    sampling: str | None = None,
    fresnel: bool | str | None = None,
    detector_spot_bins: float | None = None,
    cache: bool = True,
    progress: Progress | None = None,
) -> ScannerRender:
    """Render the deflection map of a scene with the laser deflection scanner.

    Parameters
    ----------
    scene : Scene, path, YAML text or dict
        The part (see :func:`sim.load_scene`).
    spatial : (M, N), optional
        Lines (y) × points (x); default from the scene's ``scanner`` block.
    angular : (J, K), optional
        Detector bins along the y- and x-tangent.
    field_mm : (width, height), optional
        Scanned field, centred on the axis.
    max_angle_deg : float, optional
        Detector half range; bins are uniform in tan α over ±tan(max_angle).
    rays_per_beam, beam_diameter_mm : optional
        Rays per beam (Vogel spiral over a top-hat disk) and beam diameter.
    sampling : {"beam", "object_plane"}, optional
        ``beam``: the scanner (the sample is where the beam enters).
        ``object_plane``: the 4f light-field camera (the sample is where the exit
        ray crosses the plane of focus ``focus_z_mm``, under a collimated flood with
        ``rays_per_beam`` rays per cell); focusing can put more than one cell's
        power into a cell.
    fresnel : bool or "reflect", optional
        ``True``: Fresnel transmission losses at every refraction; ``"reflect"``: Fresnel
        reflection (each refraction reflects with probability R, deterministic per ray).
    detector_spot_bins : float, optional
        Detector spot (soft binning, ``sampling="beam"`` only): each ray's power spreads
        over the bins as a Gaussian of this σ in bins — a real spot on a real detector
        array — instead of landing in one bin (0). Part of the setup, so of the render's
        cache key (left out of it while 0). Default from the scene's ``scanner`` block.
    cache : bool
        Read and write the on-disk cache.
    progress : callable, optional
        ``progress(lines_done, lines_total)`` after each block of lines (renders in ~20
        blocks when given; not called on a cache hit).

    Returns
    -------
    ScannerRender
        ``deflection_map`` float32 (M, N, J, K), ``psd`` float32 (M, N, 2) (x, y),
        ``intensity`` float32 (M, N), ``x_mm`` (N,), ``y_mm`` (M,), ``object_mask``
        bool (M, N), ``truth`` (list of :class:`DefectTruth`).
    """
    scene = load_scene(scene)
    setup = _overridden(scene.scanner, "render_scanner: invalid setup", dict(
        spatial=spatial, angular=angular, field_mm=field_mm, max_angle_deg=max_angle_deg,
        rays_per_beam=rays_per_beam, beam_diameter_mm=beam_diameter_mm, sampling=sampling,
        fresnel=fresnel, detector_spot_bins=detector_spot_bins))
    setup_json = setup.model_dump(mode="json")
    scene_json = scene.model_dump(mode="json")
    key = _cache.cache_key("scanner", scene_json, setup_json, _tracer.TRACER_VERSION)
    path = _cache.cache_path("scanner", scene.name, key)
    arrays = _cached(path, cache, lambda: _scanner_arrays(scene, setup, progress))
    return ScannerRender(
        deflection_map=arrays["deflection_map"], psd=arrays["psd"],
        intensity=arrays["intensity"], x_mm=arrays["x_mm"], y_mm=arrays["y_mm"],
        object_mask=arrays["object_mask"], truth=_truth_from(arrays),
        angular=tuple(setup.angular), max_angle_deg=setup.max_angle_deg,
        scene_hash=scene.hash(), sampling=setup.sampling, setup=setup_json)


_RAYS_PER_BLOCK = 4_000_000  # bounds the per-ray result arrays (~50 bytes a ray)


_CANCEL_RAYS = 500_000  # rays traced between two cancellation checks (~1 s on one core)


def _chunks(rows: int, progress: Progress | None, rays_per_row: int,
            traced_per_row: int | None = None) -> list[tuple[int, int]]:
    """Row ranges to render in turn: ~20 for a progress bar, never so many rays at once
    that the per-ray results (``rays_per_row``) outgrow memory, and at most about
    ``_CANCEL_RAYS`` traced rays (``traced_per_row``) between two checks, so a cancelled
    render (:mod:`pipeline.cancel`) stops within about a second. The blocks do not change
    the result (every kernel seeds its rays by absolute row)."""
    step = rows if progress is None else max(1, math.ceil(rows / 20))
    step = max(1, min(step, _RAYS_PER_BLOCK // max(1, rays_per_row)))
    if traced_per_row is not None:
        step = max(1, min(step, _CANCEL_RAYS // max(1, traced_per_row)))
    return [(a, min(rows, a + step)) for a in range(0, rows, step)]


def _scanner_arrays(scene: Scene, s: ScannerSetup,
                    progress: Progress | None = None) -> dict[str, np.ndarray]:
    c = compile_scene(scene)
    M, N = s.spatial
    J, K = s.angular
    xs = _centres(N, s.field_mm[0])
    ys = _centres(M, s.field_mm[1])
    tmax = math.tan(math.radians(s.max_angle_deg))
    z0 = float(c.bound_center[2] - c.bound_radius - 1.0)
    # beam mode keeps only per-beam sums: chunk for progress only
    chunks = _chunks(M, progress, 1 if s.sampling == "beam" else N * s.rays_per_beam,
                     N * s.rays_per_beam)
    if s.sampling == "beam":
        parts = []
        for a, b in chunks:
            cancel.check("render")
            with _KERNEL_LOCK:
                parts.append(_tracer.scanner_kernel(
                    *_kernel_args(c), xs, ys[a:b], a, z0, s.beam_diameter_mm / 2,
                    s.rays_per_beam, tmax, J, K, _fresnel_mode(s.fresnel),
                    float(s.detector_spot_bins)))
            if progress is not None:
                progress(b, M)
        dm, wsum, inten, hits, touched = (np.concatenate([p[i] for p in parts])
                                          for i in range(5))
        dil = s.beam_diameter_mm / 2
    else:
        cw, ch = s.field_mm[0] / N, s.field_mm[1] / M
        dm = np.zeros(M * N * J * K)
        inten = np.zeros(M * N)
        wsum = np.zeros((2, M * N))
        hits = np.zeros(M * N)
        touched = np.zeros(M * N, np.int64)
        for a, b in chunks:
            cancel.check("render")
            with _KERNEL_LOCK:
                cin, cout, bins, pw, tan, hit, ray_bits = _tracer.object_plane_kernel(
                    *_kernel_args(c), float(xs[0] - cw / 2), float(ys[0] - ch / 2), cw, ch,
                    M, N, a, b, z0, float(s.focus_z_mm), s.rays_per_beam, tmax, J, K,
                    _fresnel_mode(s.fresnel))
            ok = bins >= 0
            dm += np.bincount(cout[ok] * (J * K) + bins[ok], weights=pw[ok],
                              minlength=M * N * J * K)
            inten += np.bincount(cout[ok], weights=pw[ok], minlength=M * N)
            for i in range(2):
                wsum[i] += np.bincount(cout[ok], weights=pw[ok] * tan[ok, i], minlength=M * N)
            hits += np.bincount(cin, weights=hit.astype(float), minlength=M * N)
            # the 4f camera sees a defect in the cell where the touched ray crosses the focus
            sel = (ray_bits != 0) & (cout >= 0)
            np.bitwise_or.at(touched, cout[sel], ray_bits[sel])
            if progress is not None:
                progress(b, M)
        dm = dm.reshape(M, N, J, K)
        inten = inten.reshape(M, N)
        wsum = np.moveaxis(wsum, 0, -1).reshape(M, N, 2)
        hits = hits.reshape(M, N) / s.rays_per_beam
        touched = touched.reshape(M, N)
        dil = 0.5 * math.hypot(cw, ch)
    psd = np.where(inten[..., None] > 0, wsum / np.maximum(inten[..., None], 1e-300), 0.0)
    object_mask = hits >= 0.5
    truth = _truth(c, xs, ys, dil, object_mask, touched)
    return {"deflection_map": np.asarray(dm, np.float32), "psd": psd.astype(np.float32),
            "intensity": np.asarray(inten, np.float32), "x_mm": xs, "y_mm": ys,
            "object_mask": object_mask, **_truth_arrays(truth, (M, N))}


# ----------------------------------------------------------------------------- camera
def _emitter(scene: Scene, kind: str) -> tuple[np.ndarray, tuple[int, int], dict[str, Any]]:
    """Kernel parameter row, emitter shape and the public geometry dict of an emitter."""
    e = scene.emitters.darkfield_setup if kind == "darkfield" else getattr(scene.emitters, kind)
    info: dict[str, Any] = {"kind": kind, **e.model_dump(mode="json")}
    if kind == "darkfield":
        src = _darkfield_sources(e)
        info["positions_mm"] = src[:, :3]  # (C, 3) source centres in the part frame
        return src, (1, len(e.sources)), info
    if kind in ("area", "collimated"):
        em = np.array([0.0 if kind == "area" else 1.0, -e.distance_mm,
                       math.cos(math.radians(e.cone_deg)), e.size_mm[0] / 2, e.size_mm[1] / 2])
        return em, (1, 1), info
    if kind == "display":
        rows, cols = e.pixels
        em = np.array([2.0, -e.distance_mm, math.cos(math.radians(e.cone_deg)), 0, 0,
                       -cols * e.pixel_mm / 2, -rows * e.pixel_mm / 2, e.pixel_mm, rows, cols])
        return em, (rows, cols), info
    em = np.zeros(26)
    em[0] = 3.0
    if kind == "schlieren":
        rows, cols = e.pixels
        em[1:4] = (0, 0, -e.distance_mm)
        em[4:13] = np.eye(3).ravel()
        em[13:20] = (e.aperture_mm, e.aperture_mm / 2, e.focal_mm, 1, 1, 1.0, 0.0)
        em[20:26] = (rows, cols, -cols * e.pixel_mm / 2, -rows * e.pixel_mm / 2, e.pixel_mm, 1.0)
        info["tan_per_pixel"] = e.pixel_mm / e.focal_mm
        return em, (rows, cols), info
    # light-field generator
    V, U = e.display
    lr, lc = e.lens_grid
    th = math.radians(e.rotation_deg)
    cr, sr = math.cos(th), math.sin(th)
    x0 = e.display_offset_mm[0] - U * e.display_pixel_mm / 2
    y0 = e.display_offset_mm[1] - V * e.display_pixel_mm / 2
    em[1:4] = (0, 0, -e.distance_mm)
    em[4:13] = rot_xy(e.tilt_deg).T.ravel()
    lens_r = e.lens_diameter_mm / 2 if e.lens_diameter_mm < e.pitch_mm else 0.0
    em[13:20] = (e.pitch_mm, lens_r, e.f_ml_mm, lr, lc, cr, sr)
    em[20:26] = (V, U, x0, y0, e.display_pixel_mm, e.crosstalk)
    jj, ii = np.meshgrid(np.arange(lc), np.arange(lr))
    ax = (jj.ravel() + 0.5 - lc / 2) * e.pitch_mm
    ay = (ii.ravel() + 0.5 - lr / 2) * e.pitch_mm
    cx, cy = cr * ax - sr * ay, sr * ax + cr * ay
    col_f = (cx - x0) / e.display_pixel_mm
    row_f = (cy - y0) / e.display_pixel_mm
    central = np.stack([np.floor(row_f), np.floor(col_f)], 1).astype(np.int64)
    off = (central[:, 0] < 0) | (central[:, 0] >= V) | (central[:, 1] < 0) | (central[:, 1] >= U)
    central[off] = -1
    info.update(
        lens_index=np.stack([ii.ravel(), jj.ravel()], 1),  # (L, 2) [row, col] in the lens grid
        lens_centers_mm=np.stack([cx, cy], 1),  # (L, 2) [x, y] in the generator plane
        lens_centers_px=np.stack([row_f, col_f], 1),  # (L, 2) [row, col], continuous
        central_pixels=central,  # (L, 2) [row, col] ground truth; -1 off the display
        lens_pitch_px=e.pitch_mm / e.display_pixel_mm,
        f_ml_mm=e.f_ml_mm,
        total_range_deg=2 * math.degrees(math.atan(e.lens_diameter_mm / 2 / e.f_ml_mm)),
        tan_per_pixel=e.display_pixel_mm / e.f_ml_mm,
    )
    return em, (V, U), info


def render_camera(
    scene: Scene | str | dict,
    emitter: str = "lfg",
    *,
    shape: tuple[int, int] | None = None,
    pixel_mm: float | None = None,
    samples_per_pixel: int | None = None,
    acceptance_deg: float | None = None,
    fresnel: bool | str | None = None,
    cache: bool = True,
    progress: Progress | None = None,
) -> CameraRender:
    """Render the light transport matrix of a telecentric camera and an emitter.

    Parameters
    ----------
    scene : Scene, path, YAML text or dict
        The part; its ``camera`` and ``emitters`` blocks give the setup.
    emitter : {"area", "collimated", "display", "schlieren", "lfg", "darkfield"}
        The light source: behind the part (z < 0), or for ``"darkfield"`` the C small
        sources of ``emitters.darkfield`` anywhere around it (one column per source;
        Fresnel surface reflections and defect scattering always on).
    shape, pixel_mm, samples_per_pixel, acceptance_deg, fresnel : optional
        Override the scene's ``camera`` block: (H, W) pixels, pixel pitch on the object,
        rays of sight per pixel, half-angle accepted by the telecentric stop.
    cache : bool
        Read and write the on-disk cache.
    progress : callable, optional
        ``progress(rows_done, rows_total)`` after each block of camera rows.

    Returns
    -------
    CameraRender
        ``transport`` CSR float32 (H*W, P), ``image_shape`` (H, W), ``emitter_shape``,
        ``x_mm`` (W,), ``y_mm`` (H,), ``object_mask`` (H, W), ``truth``, ``emitter`` dict.
    """
    scene = load_scene(scene)
    if emitter not in EMITTERS:
        raise ValueError(f"render_camera: emitter {emitter!r} is not one of {EMITTERS}")
    cam = _overridden(scene.camera, "render_camera: invalid camera setup", dict(
        shape=shape, pixel_mm=pixel_mm, samples_per_pixel=samples_per_pixel,
        acceptance_deg=acceptance_deg, fresnel=fresnel))
    e_setup = (scene.emitters.darkfield_setup if emitter == "darkfield"
               else getattr(scene.emitters, emitter))
    setup_json = {"camera": cam.model_dump(mode="json"), "emitter": emitter,
                  "emitter_setup": e_setup.model_dump(mode="json")}
    # the camera render depends on the scene's part, not on its scanner block
    scene_json = scene.model_dump(mode="json", exclude={"scanner", "camera", "emitters"})
    key = _cache.cache_key("camera", scene_json, setup_json, _tracer.TRACER_VERSION)
    path = _cache.cache_path(f"camera-{emitter}", scene.name, key)
    em, eshape, info = _emitter(scene, emitter)
    arrays = _cached(path, cache, lambda: _darkfield_arrays(scene, cam, em, progress)
                     if emitter == "darkfield"
                     else _camera_arrays(scene, cam, em, eshape, progress))
    H, W = cam.shape
    P = eshape[0] * eshape[1]
    T = sp.csr_matrix((arrays["t_data"], arrays["t_indices"], arrays["t_indptr"]),
                      shape=(H * W, P))
    return CameraRender(
        transport=T, image_shape=(H, W), emitter_shape=eshape, x_mm=arrays["x_mm"],
        y_mm=arrays["y_mm"], object_mask=arrays["object_mask"], truth=_truth_from(arrays),
        emitter=info, emitter_kind=emitter, scene_hash=scene.hash(), setup=setup_json)


def _camera_arrays(scene: Scene, cam: CameraSetup, em: np.ndarray, eshape: tuple[int, int],
                   progress: Progress | None = None) -> dict[str, np.ndarray]:
    c = compile_scene(scene)
    H, W = cam.shape
    P = eshape[0] * eshape[1]
    z_start = float(max(c.bound_center[2] + c.bound_radius + 1.0, 1.0))
    parts = []
    for a, b in _chunks(H, progress, W * cam.samples_per_pixel, W * cam.samples_per_pixel):
        cancel.check("render")
        with _KERNEL_LOCK:
            parts.append(_tracer.camera_kernel(
                *_kernel_args(c), H, W, a, b, cam.pixel_mm,
                math.tan(math.radians(cam.acceptance_deg)), z_start, cam.samples_per_pixel,
                em, _fresnel_mode(cam.fresnel)))
        if progress is not None:
            progress(b, H)
    idx, w, hits, touched = (np.concatenate([p[i] for p in parts]) for i in range(4))
    rows = np.repeat(np.arange(H * W, dtype=np.int64), cam.samples_per_pixel)
    flat = idx.ravel()
    ok = flat >= 0
    T = sp.coo_matrix((w.ravel()[ok], (rows[ok], flat[ok])), shape=(H * W, P),
                      dtype=np.float32).tocsr()
    T.sum_duplicates()
    T.sort_indices()
    xs = _centres(W, W * cam.pixel_mm)
    ys = _centres(H, H * cam.pixel_mm)
    object_mask = hits.reshape(H, W) >= 0.5
    truth = _truth(c, xs, ys, cam.pixel_mm / 2, object_mask, touched.reshape(H, W))
    return {"t_data": T.data.astype(np.float32), "t_indices": T.indices.astype(np.int32),
            "t_indptr": T.indptr.astype(np.int64), "x_mm": xs, "y_mm": ys,
            "object_mask": object_mask, **_truth_arrays(truth, (H, W))}


#: Share of the light meeting a defect that it scatters diffusely (dark-field renders):
#: a bubble's boundary scatters strongly, a scratch less, an absorbing inclusion hardly
#: (it swallows the light, thesis 6.3.4.3), a surface cut like a scratch; a whole-part
#: index shift does not scatter.
SCATTER_ALBEDO = {"bubble": 1.0, "scratch": 0.5, "absorber": 0.05, "surface_cut": 0.5,
                  "ior_shift": 0.0}


def _darkfield_sources(e) -> np.ndarray:
    """(C, 4) rows (x, y, z, radius_mm) of the dark-field sources in the part frame."""
    rows = []
    for src in e.sources:
        th, ph = math.radians(src.polar_deg), math.radians(src.azimuth_deg)
        rows.append((e.distance_mm * math.sin(th) * math.cos(ph),
                     e.distance_mm * math.sin(th) * math.sin(ph),
                     e.distance_mm * math.cos(th), e.source_radius_mm))
    return np.asarray(rows, np.float64)


def _darkfield_arrays(scene: Scene, cam: CameraSetup, sources: np.ndarray,
                      progress: Progress | None = None) -> dict[str, np.ndarray]:
    c = compile_scene(scene)
    e = scene.emitters.darkfield_setup
    H, W = cam.shape
    n_def = max(1, len(c.defect_volumes))
    albedo = np.zeros(n_def)
    depth = np.zeros(n_def)
    for i, v in enumerate(c.defect_volumes):
        albedo[i] = SCATTER_ALBEDO.get(v["kind"], 0.0)
        # spheres: their centre's depth; scratches: the part's middle plane (their
        # surface lies within half a thickness of it, a small change of distance)
        depth[i] = float(np.asarray(v["center"], float)[2])
    # the camera looks from +z; start the rays of sight above the part
    z_start = float(max(c.bound_center[2] + c.bound_radius + 1.0, 1.0))
    with _KERNEL_LOCK:
        t, hits, touched = _tracer.darkfield_kernel(
            *_kernel_args(c), H, W, cam.pixel_mm, math.tan(math.radians(cam.acceptance_deg)),
            z_start, cam.samples_per_pixel, np.ascontiguousarray(sources), albedo, depth,
            float(e.scatter_g), float(e.scatter_gain))
    if progress is not None:
        progress(H, H)
    T = sp.csr_matrix(t)
    T.eliminate_zeros()
    xs = _centres(W, W * cam.pixel_mm)
    ys = _centres(H, H * cam.pixel_mm)
    object_mask = hits.reshape(H, W) >= 0.5
    truth = _truth(c, xs, ys, cam.pixel_mm / 2, object_mask, touched.reshape(H, W))
    return {"t_data": T.data.astype(np.float32), "t_indices": T.indices.astype(np.int32),
            "t_indptr": T.indptr.astype(np.int64), "x_mm": xs, "y_mm": ys,
            "object_mask": object_mask, **_truth_arrays(truth, (H, W))}


def render_setup(scene: Scene | str | dict, setup: str = "scanner", *, cache: bool = True,
                 progress: Progress | None = None) -> ScannerRender | CameraRender:
    """Render one named setup with the scene's own settings (what ``station render`` runs).

    Parameters
    ----------
    scene : Scene, path, YAML text or dict
    setup : str
        ``"scanner"`` (laser deflection scanner), ``"lf4f"`` (4f light-field camera: the
        scanner block with ``sampling="object_plane"``) or a camera emitter name
        (:data:`EMITTERS`).
    cache, progress
        As for :func:`render_scanner`.

    Returns
    -------
    ScannerRender or CameraRender
    """
    if setup == "scanner":
        return render_scanner(scene, cache=cache, progress=progress)
    if setup == "lf4f":
        return render_scanner(scene, sampling="object_plane", cache=cache, progress=progress)
    if setup in EMITTERS:
        return render_camera(scene, setup, cache=cache, progress=progress)
    raise ValueError(f"render_setup: setup {setup!r} is not one of {SETUPS}")

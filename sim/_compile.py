"""Compile a :class:`~sim.scene.Scene` into the flat arrays the tracer kernels read.

Design choice ("model no more than a scene needs"): a part is a few analytic
primitives -- sphere, plane, cylinder, height field, undulated cylinder --
each in its own local frame, and a priority list of *media*. A medium is the
intersection (AND) of primitive half-spaces; the first medium that contains a
point decides its refractive index, so CSG differences (bubbles, cuts, the
air inside a vial) are just media listed before the glass. The tracer finds
the nearest primitive crossing, classifies the points just before and after
it, and refracts only where the medium really changes.

Primitive row layout (float64, ``PRIM_W`` wide)::

    0 type  1..3 origin (world)  4..12 R (world -> local, row-major)
    13..23 type parameters (see ``_tracer``)  24 scratch start  25 scratch count
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.scene import (
    AbsorberDefect,
    BubbleDefect,
    CylinderObject,
    EmptyObject,
    FreeformObject,
    IorShiftDefect,
    LensObject,
    PlateObject,
    PrismFeature,
    RippleFeature,
    Scene,
    ScratchDefect,
    SurfaceCutDefect,
    VialObject,
    _sag,
)

PRIM_W = 26
SPHERE, PLANE, CYL, HFIELD, UCYL = 0, 1, 2, 3, 4
FEAT_W = 12
RIPPLE, PRISM = 0, 1
MEDIUM_W = 6  # n, mu, opaque, term start, term count, is_part
SCRATCH_W = 10  # prim, x0, y0, x1, y1, half width, sigma rad, grain, seed, defect index
MAX_DEFECTS = 62  # defect hits travel as bits of an int64


def rot_xy(tilt_deg: tuple[float, float]) -> np.ndarray:
    """Rotation (local -> world) for a tilt about x by tilt[0], then about y by tilt[1]."""
    ax, ay = (math.radians(t) for t in tilt_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    ry = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    return ry @ rx


def _frame_for_normal(n: np.ndarray) -> np.ndarray:
    """Orthogonal R whose third row is the unit vector ``n`` (local z = n · p)."""
    n = n / np.linalg.norm(n)
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(n, a)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    return np.stack([u, v, n])


# local z along the part's x, y or z axis (for cylinders)
_AXIS_FRAME = {
    "x": np.array([[0.0, 1, 0], [0, 0, 1], [1, 0, 0]]),
    "y": np.array([[1.0, 0, 0], [0, 0, 1], [0, 1, 0]]),
    "z": np.eye(3),
}


@dataclass
class _Prim:
    kind: int
    origin: np.ndarray  # part frame
    rot: np.ndarray  # part -> local
    params: tuple[float, ...] = ()


@dataclass
class Compiled:
    """Flat arrays for the kernels plus what the renders need for truth masks."""

    prims: np.ndarray  # float64 (P, PRIM_W)
    feats: np.ndarray  # float64 (F, FEAT_W)
    media: np.ndarray  # float64 (Q, MEDIUM_W)
    terms: np.ndarray  # int64 (T, 2): prim, want_inside
    scratches: np.ndarray  # float64 (S, SCRATCH_W)
    frame: np.ndarray  # float64 (12,): part origin (world), R world -> part
    bound_center: np.ndarray  # float64 (3,) world
    bound_radius: float
    prim_defect: np.ndarray  # int64 (P,): defect index of each primitive, -1 for the part
    part_terms: np.ndarray  # int64 (T', 2): the solid of the intact part
    defect_volumes: list[dict]  # per defect: kind, name, center (world), radius, terms


class _Builder:
    def __init__(self) -> None:
        self.prims: list[_Prim] = []
        self.feats: list[list[float]] = []
        self.media: list[tuple[float, float, float, list[tuple[int, bool]], bool]] = []

    def add(self, prim: _Prim) -> int:
        self.prims.append(prim)
        return len(self.prims) - 1

    def sphere(self, center, radius) -> int:
        return self.add(_Prim(SPHERE, np.asarray(center, float), np.eye(3), (radius,)))

    def plane(self, point, outward) -> int:
        """Half-space n · (p - point) < 0 is 'inside'."""
        return self.add(_Prim(PLANE, np.asarray(point, float),
                              _frame_for_normal(np.asarray(outward, float))))

    def cyl(self, center, axis_frame, radius) -> int:
        return self.add(_Prim(CYL, np.asarray(center, float), axis_frame, (radius,)))


def _surface(b: _Builder, radius: float | None, vertex_z: float, cylindrical: bool,
             glass_side: int) -> tuple[int, bool]:
    """One refracting surface at ``vertex_z``; glass lies towards ``glass_side`` (+1: +z)."""
    if radius is None:
        return b.plane((0, 0, vertex_z), (0, 0, -glass_side)), True
    center = (0.0, 0.0, vertex_z + radius)
    idx = b.cyl(center, _AXIS_FRAME["y"], abs(radius)) if cylindrical else b.sphere(
        center, abs(radius))
    # Glass is inside the sphere when the centre lies on the glass side of the vertex.
    return idx, (radius > 0) == (glass_side > 0)


def _box_sides(b: _Builder, half_x: float, half_y: float) -> list[tuple[int, bool]]:
    return [(b.plane((half_x, 0, 0), (1, 0, 0)), True),
            (b.plane((-half_x, 0, 0), (-1, 0, 0)), True),
            (b.plane((0, half_y, 0), (0, 1, 0)), True),
            (b.plane((0, -half_y, 0), (0, -1, 0)), True)]


def _lens(b: _Builder, o: LensObject) -> tuple[list, dict, float]:
    tc = o.center_thickness_mm
    front = _surface(b, o.front_radius_mm, -tc / 2, o.cylindrical, +1)
    back = _surface(b, o.back_radius_mm, tc / 2, o.cylindrical, -1)
    terms = [front, back]
    half = o.diameter_mm / 2
    if o.aperture == "round":
        terms.append((b.cyl((0, 0, 0), np.eye(3), half), True))
    else:
        terms += _box_sides(b, half, half)
    h = half * math.sqrt(2) if o.aperture == "square" and not o.cylindrical else half
    s1, s2 = _sag(o.front_radius_mm, h), _sag(o.back_radius_mm, h)
    # Concave surfaces leave "outside the sphere" unbounded along z: close the solid with
    # planes just beyond the glass's axial extent (they never touch the glass).
    z_lo = min(-tc / 2, -tc / 2 + s1) - 0.01
    z_hi = max(tc / 2, tc / 2 + s2) + 0.01
    terms += [(b.plane((0, 0, z_lo), (0, 0, -1)), True), (b.plane((0, 0, z_hi), (0, 0, 1)), True)]
    reach = max(abs(z_lo), abs(z_hi))
    return terms, {"front": front[0], "back": back[0]}, math.hypot(half * math.sqrt(2), reach)


def _plate(b: _Builder, o: PlateObject) -> tuple[list, dict, float]:
    t, r = o.thickness_mm, o.radius_mm
    if r is None:
        front, back = _surface(b, None, -t / 2, False, +1), _surface(b, None, t / 2, False, -1)
        sag = 0.0
    else:
        center = (0.0, 0.0, -t / 2 + r)
        r_back = abs(r) - t if r > 0 else abs(r) + t
        mk = (lambda rad: b.cyl(center, _AXIS_FRAME["y"], rad)) if o.cylindrical else (
            lambda rad: b.sphere(center, rad))
        front = (mk(abs(r)), r > 0)
        back = (mk(r_back), r < 0)
        diag = math.hypot(o.width_mm, o.height_mm) / 2
        sag = abs(r) - math.sqrt(r * r - diag * diag)
    terms = [front, back, *_box_sides(b, o.width_mm / 2, o.height_mm / 2)]
    radius = math.hypot(math.hypot(o.width_mm, o.height_mm) / 2, t / 2 + sag)
    return terms, {"front": front[0], "back": back[0]}, radius


def _cylinder(b: _Builder, o: CylinderObject) -> tuple[list, dict, float]:
    frame = _AXIS_FRAME[o.axis]
    u = o.undulation
    half_len = o.length_mm / 2
    if u.amplitude_mm > 0:
        side = b.add(_Prim(UCYL, np.zeros(3), frame,
                           (o.radius_mm, u.amplitude_mm, u.period_mm, math.radians(u.phase_deg),
                            half_len, min(u.period_mm / 12, o.radius_mm / 24))))
    else:
        side = b.cyl((0, 0, 0), frame, o.radius_mm)
    axis = frame[2]
    terms = [(side, True), (b.plane(axis * half_len, axis), True),
             (b.plane(-axis * half_len, -axis), True)]
    return terms, {}, math.hypot(o.radius_mm + u.amplitude_mm, half_len)


def _vial(b: _Builder, o: VialObject) -> tuple[list, dict, float, list]:
    frame = _AXIS_FRAME[o.axis]
    axis = frame[2]
    half = o.height_mm / 2
    ends = [(b.plane(axis * half, axis), True), (b.plane(-axis * half, -axis), True)]
    outer = b.cyl((0, 0, 0), frame, o.outer_radius_mm)
    inner = b.cyl((0, 0, 0), frame, o.outer_radius_mm - o.wall_thickness_mm)
    fill = [(inner, True), *ends]
    return [(outer, True), *ends], {}, math.hypot(o.outer_radius_mm, half), fill


def _feature_rows(o: FreeformObject) -> list[list[float]]:
    rows = []
    for f in o.features:
        x0, y0, x1, y1 = f.region_mm
        if isinstance(f, RippleFeature):
            a = math.radians(f.angle_deg)
            rows.append([RIPPLE, min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1),
                         f.amplitude_mm, f.period_mm, math.cos(a), math.sin(a),
                         math.radians(f.phase_deg), 0, 0])
        elif isinstance(f, PrismFeature):
            a = math.radians(f.orientation_deg)
            rows.append([PRISM, min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1),
                         math.tan(math.radians(f.angle_deg)), f.pitch_mm, math.cos(a),
                         math.sin(a), math.radians(f.phase_deg), 0, 0])
    return rows


def _freeform(b: _Builder, o: FreeformObject) -> tuple[list, dict, float]:
    t = o.thickness_mm
    curv = 0.0 if o.base_radius_mm is None else 1.0 / o.base_radius_mm
    rows = _feature_rows(o)
    start = len(b.feats)
    b.feats.extend(rows)
    hx, hy = o.width_mm / 2 + 0.5, o.height_mm / 2 + 0.5
    scales = [r[6] for r in rows] or [4.0]
    step = max(0.005, min(0.5, min(scales) / 10))
    # Height range: base sag over the part plus the feature amplitudes (conservative).
    diag = math.hypot(hx, hy)
    sag = abs(curv) * diag * diag / (1 + math.sqrt(max(0.0, 1 - (curv * diag) ** 2)))
    extra = sum(abs(r[5]) if r[0] == RIPPLE else abs(r[5]) * r[6] / 2 for r in rows)
    lo_sag, hi_sag = (0.0, sag) if curv >= 0 else (-sag, 0.0)
    front = b.add(_Prim(HFIELD, np.array([0, 0, -t / 2]), np.eye(3),
                        (start, len(rows), curv, lo_sag - extra - 1e-3, hi_sag + extra + 1e-3,
                         hx, hy, step)))
    back = b.add(_Prim(HFIELD, np.array([0, 0, t / 2]), np.eye(3),
                       (start, 0, curv, lo_sag - 1e-3, hi_sag + 1e-3, hx, hy,
                        max(0.05, min(0.5, diag / 40)))))
    terms = [(front, False), (back, True), *_box_sides(b, o.width_mm / 2, o.height_mm / 2)]
    return terms, {"front": front, "back": back}, math.hypot(diag, t / 2 + sag + extra)


def compile_scene(scene: Scene) -> Compiled:
    """Build the kernel arrays of ``scene`` (pose applied, defects included)."""
    b = _Builder()
    o = scene.object
    fill_terms = None
    if isinstance(o, LensObject):
        part_terms, surfaces, radius = _lens(b, o)
    elif isinstance(o, PlateObject):
        part_terms, surfaces, radius = _plate(b, o)
    elif isinstance(o, CylinderObject):
        part_terms, surfaces, radius = _cylinder(b, o)
    elif isinstance(o, VialObject):
        part_terms, surfaces, radius, fill_terms = _vial(b, o)
    elif isinstance(o, FreeformObject):
        part_terms, surfaces, radius = _freeform(b, o)
    elif isinstance(o, EmptyObject):
        part_terms, surfaces, radius = [], {}, 0.0
    else:  # pragma: no cover - the scene model forbids it
        raise ValueError(f"unknown object kind {o.kind!r}")

    ior = o.ior
    for d in scene.defects:
        if isinstance(d, IorShiftDefect):
            ior = ior * (1 + d.relative) if d.relative is not None else ior + d.delta
    if not 1.0 <= ior <= 4.0:
        raise ValueError(f"ior_shift gives an index of {ior:.4f}, outside 1..4")

    rot = rot_xy(scene.pose.tilt_deg)  # part -> world
    shift = np.asarray(scene.pose.shift_mm, float)
    names = scene.defect_names()
    media: list[tuple[float, float, float, list, bool]] = []
    volumes: list[dict] = []
    scratches: list[list[float]] = []
    defect_of: dict[int, int] = {}
    if len(scene.defects) > MAX_DEFECTS:
        raise ValueError(f"defects: {len(scene.defects)} defects in one scene, at most "
                         f"{MAX_DEFECTS}; split the part into several scenes")
    for i, d in enumerate(scene.defects):
        vol = {"kind": d.kind, "name": names[i]}
        if isinstance(d, BubbleDefect | AbsorberDefect | SurfaceCutDefect):
            s = b.sphere(d.center_mm, d.radius_mm)
            defect_of[s] = i
            if isinstance(d, BubbleDefect):
                media.append((d.ior, 0.0, 0.0, [(s, True)], False))
            elif isinstance(d, AbsorberDefect):
                opaque = d.absorption_per_mm is None
                media.append((ior, d.absorption_per_mm or 0.0, float(opaque), [(s, True)], True))
            else:
                media.append((1.0, 0.0, 0.0, [(s, True)], False))
            vol.update(center=shift + rot @ np.asarray(d.center_mm, float), radius=d.radius_mm,
                       terms=[(s, True)], sphere=True)
            # the tracer skips everything outside the bounding sphere: keep defects inside
            radius = max(radius, float(np.linalg.norm(d.center_mm)) + d.radius_mm)
        elif isinstance(d, ScratchDefect):
            prim = surfaces[d.surface]
            seed = (scene.seed * 1000003 + i * 7919 + 12345) % (2**31)
            scratches.append([prim, *d.start_mm, *d.end_mm, d.width_mm / 2,
                              math.radians(d.roughness_deg), d.grain_mm, seed, i])
            mid = np.array([(d.start_mm[0] + d.end_mm[0]) / 2, (d.start_mm[1] + d.end_mm[1]) / 2,
                            0.0])
            vol.update(center=shift + rot @ mid, start=d.start_mm, end=d.end_mm,
                       half_width=d.width_mm / 2)
        else:  # ior_shift: the whole part
            vol.update(center=shift.copy())
        volumes.append(vol)
    if fill_terms is not None:
        media.append((scene.object.fill_ior, 0.0, 0.0, fill_terms, False))
    if part_terms:
        media.append((ior, 0.0, 0.0, part_terms, True))

    # scratches are looked up per primitive: sort by primitive
    scratches.sort(key=lambda r: r[0])
    prim_rows = np.zeros((len(b.prims), PRIM_W))
    for k, p in enumerate(b.prims):
        r_world = p.rot @ rot.T
        o_world = shift + rot @ p.origin
        prim_rows[k, 0] = p.kind
        prim_rows[k, 1:4] = o_world
        prim_rows[k, 4:13] = r_world.ravel()
        prim_rows[k, 13:13 + len(p.params)] = p.params
        own = [j for j, s in enumerate(scratches) if s[0] == k]
        prim_rows[k, 24] = own[0] if own else 0
        prim_rows[k, 25] = len(own)

    term_rows: list[tuple[int, int]] = []
    med_rows = np.zeros((len(media), MEDIUM_W))
    for k, (n, mu, opaque, terms, is_part) in enumerate(media):
        med_rows[k] = (n, mu, opaque, len(term_rows), len(terms), float(is_part))
        term_rows.extend((p, int(w)) for p, w in terms)
    frame = np.concatenate([shift, rot.T.ravel()])
    return Compiled(
        prims=prim_rows,
        feats=np.asarray(b.feats, float).reshape(-1, FEAT_W),
        media=med_rows,
        terms=np.asarray(term_rows, np.int64).reshape(-1, 2),
        scratches=np.asarray(scratches, float).reshape(-1, SCRATCH_W),
        frame=frame,
        bound_center=shift.copy(),
        bound_radius=radius + 0.5,
        prim_defect=np.array([defect_of.get(k, -1) for k in range(len(b.prims))], np.int64),
        part_terms=np.asarray([(p, int(w)) for p, w in part_terms], np.int64).reshape(-1, 2),
        defect_volumes=volumes,
    )

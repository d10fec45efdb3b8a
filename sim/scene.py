"""Scene model: one simulated transparent part, its pose, defects and setups.

A scene is loaded from a YAML file, YAML text or a dict (:func:`load_scene`)
and validated into frozen pydantic models. Lengths are in mm, angles in
degrees. The part frame has its origin in the middle of the part on the
optical axis (+z, light travels from z < 0 to z > 0); ``pose`` moves the
part (with its defects) in that frame.

Design choice: the scene only *describes* the part. :mod:`sim._compile`
turns it into a handful of analytic primitives for the tracer, so the model
stays a plain, hashable record that keys the render cache. Manufacturing
variation is a separate, seeded step (:meth:`Scene.instance`) that returns a
new, fully determined scene; the nominal scene never changes by itself.

The keys are documented in ``config/scenes/README.md``; a bad key raises
:class:`SceneError` naming the key path and the reason.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import stat
import typing
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    model_serializer,
    model_validator,
)

__all__ = [
    "AbsorberDefect",
    "AreaEmitter",
    "BubbleDefect",
    "CameraSetup",
    "CollimatedEmitter",
    "CylinderObject",
    "DarkfieldEmitter",
    "DarkfieldSource",
    "DisplayEmitter",
    "Emitters",
    "EmptyObject",
    "FreeformObject",
    "IorShiftDefect",
    "LensObject",
    "LfgEmitter",
    "PlateObject",
    "Pose",
    "PrismFeature",
    "RippleFeature",
    "ScannerSetup",
    "Scene",
    "SceneError",
    "SchlierenEmitter",
    "ScratchDefect",
    "SurfaceCutDefect",
    "Undulation",
    "Variation",
    "VialObject",
    "load_scene",
    "scene_file",
    "wrap_phase_deg",
]

SCENES_DIR = Path(__file__).resolve().parent.parent / "config" / "scenes"

#: Upper bounds of every size in a scene (checked at validation, so a scene from the API
#: cannot ask the renderer for more memory or time than a station has; see
#: ``config/scenes/README.md``, "Bounds").
MAX_LENGTH_MM = 10_000.0  # any length or coordinate
MAX_SPATIAL = 4096  # scanner lines or points
MAX_ANGULAR = 64  # detector bins per axis
MAX_SCAN_RAYS = 1 << 27  # lines × points × rays per beam
MAX_MAP_VALUES = 1 << 28  # lines × points × J × K (the deflection map, float32)
MAX_CAMERA_PIXELS = 4096  # camera rows or columns
MAX_CAMERA_RAYS = 1 << 27  # rows × columns × samples per pixel
MAX_EMITTER_PIXELS = 4096  # display / generator rows or columns
MAX_EMITTER_SIZE = 1 << 22  # display pixels in all (transport matrix columns)
MAX_LENS_GRID = 1024  # microlens rows or columns
MAX_DEFECTS = 64
MAX_FEATURES = 64
MAX_NAME = 200
MAX_SCENE_FILE_BYTES = 1 << 20  # a scene file larger than this is refused unread

Pos = Annotated[float, Field(gt=0, le=MAX_LENGTH_MM)]
NonNeg = Annotated[float, Field(ge=0, le=MAX_LENGTH_MM)]
Ior = Annotated[float, Field(ge=1.0, le=4.0)]
Coord = Annotated[float, Field(ge=-MAX_LENGTH_MM, le=MAX_LENGTH_MM)]
Angle = Annotated[float, Field(ge=-360.0, le=360.0)]
Vec2 = tuple[Coord, Coord]
Vec3 = tuple[Coord, Coord, Coord]
Name = Annotated[str, Field(max_length=MAX_NAME)]
Radius = Annotated[float, Field(ge=-1e7, le=1e7)]  # catalogue radii (flat-ish allowed)
Spatial = Annotated[int, Field(ge=1, le=MAX_SPATIAL)]
Bins = Annotated[int, Field(ge=1, le=MAX_ANGULAR)]
Pixels = Annotated[int, Field(ge=1, le=MAX_CAMERA_PIXELS)]
EmPixels = Annotated[int, Field(ge=1, le=MAX_EMITTER_PIXELS)]


def _sag(radius: float | None, h: float) -> float:
    """Signed sag z(h) of a spherical surface of catalogue radius ``radius`` at height h."""
    if radius is None:
        return 0.0
    return h * h / (radius * (1.0 + math.sqrt(max(0.0, 1.0 - (h / radius) ** 2))))


def wrap_phase_deg(phase_deg: float) -> float:
    """``phase_deg`` in (−180, 180] (a value already there is returned unchanged, bit for bit).

    A phase enters only through a sine, so the wrap changes no surface; it keeps a lot
    drawn with a large ``phase_sigma_deg`` inside the scene's validated angle range.

    >>> wrap_phase_deg(190.0), wrap_phase_deg(-180.0), wrap_phase_deg(12.5)
    (-170.0, 180.0, 12.5)
    """
    p = float(phase_deg)
    if -180.0 < p <= 180.0:
        return p
    return 180.0 - (180.0 - p) % 360.0


class SceneError(ValueError):
    """A scene failed validation; ``key`` is the dotted path of the bad key."""

    def __init__(self, message: str, *, key: str | None = None) -> None:
        super().__init__(message)
        self.key = key


def _takes_bool(annotation: Any) -> bool:
    if annotation is bool:
        return True
    return any(_takes_bool(a) for a in typing.get_args(annotation))


def _literals(annotation: Any) -> set[Any]:
    if typing.get_origin(annotation) is Literal:
        return set(typing.get_args(annotation))
    out: set[Any] = set()
    for a in typing.get_args(annotation):
        out |= _literals(a)
    return out


class _Model(BaseModel):
    # NaN and ±inf are refused everywhere (a NaN defect centre would poison a render).
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _no_bool_for_numbers(cls, data: Any) -> Any:
        # pydantic's lax mode reads true/false as 1/0 for a number: a JSON scene that says
        # `crosstalk: false` or `center_mm: [true, 0, 0]` is a mistake, not a number.
        if not isinstance(data, dict):
            return data
        # Likewise 0/1 or "yes" are not true/false for a flag.
        for name, field in cls.model_fields.items():
            value = data.get(name)
            if value is None:
                continue
            if _takes_bool(field.annotation):
                if not isinstance(value, bool) and value not in _literals(field.annotation):
                    raise ValueError(f"{name}: expected true or false, got {value!r}")
                continue
            items = value if isinstance(value, list | tuple) else (value,)
            if any(isinstance(v, bool) for v in items):
                raise ValueError(f"{name}: expected a number, got {value!r}")
        return data


# ----------------------------------------------------------------------------- objects
class LensObject(_Model):
    """Spherical (or cylindrical) singlet: biconvex, plano-convex, meniscus.

    ``front_radius_mm`` faces the source; a radius is positive when its centre
    of curvature lies on the far side of the surface from the source; ``None``
    is flat. ``cylindrical: true`` curves the surfaces along x only (the
    cylinder axis is y).
    """

    kind: Literal["lens"] = "lens"
    diameter_mm: Pos = 25.4
    center_thickness_mm: Pos = 5.24
    front_radius_mm: Radius | None = 50.6
    back_radius_mm: Radius | None = -50.6
    ior: Ior = 1.51509
    cylindrical: bool = False
    aperture: Literal["round", "square"] = "round"

    @model_validator(mode="after")
    def _check(self) -> LensObject:
        half = self.diameter_mm / 2
        for key in ("front_radius_mm", "back_radius_mm"):
            r = getattr(self, key)
            if r is None:
                continue
            reach = half * (math.sqrt(2) if self.aperture == "square" and not self.cylindrical
                            else 1.0)
            if abs(r) <= reach:
                raise ValueError(
                    f"{key}: |{r}| mm must exceed the aperture half-size {reach:.3f} mm "
                    "(the surface would not span the part)")
        if self.edge_thickness_mm <= 0:
            raise ValueError(
                f"center_thickness_mm: {self.center_thickness_mm} mm gives an edge thickness of "
                f"{self.edge_thickness_mm:.3f} mm; make the lens thicker or the radii flatter")
        return self

    @property
    def edge_thickness_mm(self) -> float:
        """Thickness at the rim of the aperture (mm)."""
        h = self.diameter_mm / 2
        if self.aperture == "square" and not self.cylindrical:
            h *= math.sqrt(2)
        return self.center_thickness_mm - _sag(self.front_radius_mm, h) + _sag(
            self.back_radius_mm, h)


class PlateObject(_Model):
    """Flat or curved pane (door glass, cover glass) of uniform thickness.

    ``radius_mm`` is the front surface's radius (catalogue sign convention,
    ``None`` = flat); the back surface is concentric. ``cylindrical: true``
    bends the pane along x only.
    """

    kind: Literal["plate"] = "plate"
    width_mm: Pos = 40.0
    height_mm: Pos = 40.0
    thickness_mm: Pos = 3.0
    radius_mm: Radius | None = None
    cylindrical: bool = False
    ior: Ior = 1.52

    @model_validator(mode="after")
    def _check(self) -> PlateObject:
        if self.radius_mm is not None:
            half = math.hypot(self.width_mm, self.height_mm) / 2
            if abs(self.radius_mm) <= half or abs(self.radius_mm) <= self.thickness_mm:
                raise ValueError(
                    f"radius_mm: |{self.radius_mm}| mm must exceed the half diagonal "
                    f"{half:.2f} mm and the thickness")
        return self


class Undulation(_Model):
    """Radius modulation r(s) = R + amplitude · sin(2π s / period + phase) along the axis."""

    amplitude_mm: NonNeg = 0.0
    period_mm: Pos = 10.0
    phase_deg: Angle = 0.0


class CylinderObject(_Model):
    """Solid glass cylinder (glass gob) with optional surface undulations."""

    kind: Literal["cylinder"] = "cylinder"
    radius_mm: Pos = 10.0
    length_mm: Pos = 30.0
    axis: Literal["x", "y", "z"] = "y"
    undulation: Undulation = Undulation()
    ior: Ior = 1.52

    @model_validator(mode="after")
    def _check(self) -> CylinderObject:
        if self.undulation.amplitude_mm >= 0.5 * self.radius_mm:
            raise ValueError("undulation.amplitude_mm: must be below half the radius_mm")
        return self


class VialObject(_Model):
    """Thin-walled glass tube (vial body), axis across the beam, ends open."""

    kind: Literal["vial"] = "vial"
    outer_radius_mm: Pos = 8.0
    wall_thickness_mm: Pos = 1.0
    height_mm: Pos = 30.0
    axis: Literal["x", "y"] = "y"
    fill_ior: Ior = 1.0
    ior: Ior = 1.49

    @model_validator(mode="after")
    def _check(self) -> VialObject:
        if self.wall_thickness_mm >= self.outer_radius_mm:
            raise ValueError(
                f"wall_thickness_mm: {self.wall_thickness_mm} mm must be below outer_radius_mm "
                f"{self.outer_radius_mm} mm")
        return self


class RippleFeature(_Model):
    """Sinusoidal ripple zone: h += amplitude · sin(2π u / period + phase) inside a rectangle."""

    kind: Literal["ripple"] = "ripple"
    region_mm: tuple[Coord, Coord, Coord, Coord] = (-10, -10, 10, 10)  # x0, y0, x1, y1
    amplitude_mm: NonNeg = 0.05
    period_mm: Pos = 2.0
    angle_deg: Angle = 0.0  # direction u of the ripple wave vector, from +x
    phase_deg: Angle = 0.0


class PrismFeature(_Model):
    """Row of prisms: a zero-mean sawtooth of facet slope ``angle_deg`` inside a rectangle."""

    kind: Literal["prisms"] = "prisms"
    region_mm: tuple[Coord, Coord, Coord, Coord] = (-10, -10, 10, 10)
    pitch_mm: Pos = 2.0
    angle_deg: Annotated[float, Field(gt=-60, lt=60)] = 10.0
    orientation_deg: Angle = 0.0
    phase_deg: Angle = 0.0


Feature = Annotated[RippleFeature | PrismFeature, Field(discriminator="kind")]


class FreeformObject(_Model):
    """Freeform cover (headlamp lens): base curvature plus design features on the front.

    Both surfaces follow the base sphere (``base_radius_mm``, ``None`` = flat);
    the front carries the features as a height field.
    """

    kind: Literal["freeform"] = "freeform"
    width_mm: Pos = 40.0
    height_mm: Pos = 40.0
    thickness_mm: Pos = 3.0
    base_radius_mm: Radius | None = None
    features: Annotated[tuple[Feature, ...], Field(max_length=MAX_FEATURES)] = ()
    ior: Ior = 1.49

    @model_validator(mode="after")
    def _check(self) -> FreeformObject:
        if self.base_radius_mm is not None:
            half = math.hypot(self.width_mm, self.height_mm) / 2
            if abs(self.base_radius_mm) <= half:
                raise ValueError(f"base_radius_mm: |{self.base_radius_mm}| mm must exceed the "
                                 f"half diagonal {half:.2f} mm")
        return self


class EmptyObject(_Model):
    """No part in the field (calibration, "part missing")."""

    kind: Literal["none"] = "none"
    ior: Ior = 1.0


Object = Annotated[
    LensObject | PlateObject | CylinderObject | VialObject | FreeformObject | EmptyObject,
    Field(discriminator="kind"),
]


# ----------------------------------------------------------------------------- defects
class BubbleDefect(_Model):
    """Enclosed gas bubble: a sphere of index ``ior`` (default 1) inside the part."""

    kind: Literal["bubble"] = "bubble"
    name: Name | None = None
    center_mm: Vec3 = (0.0, 0.0, 0.0)
    radius_mm: Pos = 0.2
    ior: Ior = 1.0


class AbsorberDefect(_Model):
    """Absorbing inclusion: opaque sphere, or Beer absorption with ``absorption_per_mm``."""

    kind: Literal["absorber"] = "absorber"
    name: Name | None = None
    center_mm: Vec3 = (0.0, 0.0, 0.0)
    radius_mm: Pos = 0.2
    absorption_per_mm: Annotated[float, Field(gt=0)] | None = None  # None: opaque


class SurfaceCutDefect(_Model):
    """Shape defect: the part minus a sphere (CSG difference, Fig. 7.6)."""

    kind: Literal["surface_cut"] = "surface_cut"
    name: Name | None = None
    center_mm: Vec3 = (0.0, 0.0, -3.0)
    radius_mm: Pos = 1.0


class ScratchDefect(_Model):
    """Scratch: a strip of randomly perturbed surface normals on one surface."""

    kind: Literal["scratch"] = "scratch"
    name: Name | None = None
    start_mm: Vec2 = (-5.0, 0.0)
    end_mm: Vec2 = (5.0, 0.0)
    width_mm: Pos = 0.1
    roughness_deg: Annotated[float, Field(gt=0, le=45)] = 5.0
    grain_mm: Pos = 0.01
    surface: Literal["front", "back"] = "front"


class IorShiftDefect(_Model):
    """Refractive index deviation of the whole part: ``relative`` fraction or ``delta``."""

    kind: Literal["ior_shift"] = "ior_shift"
    name: Name | None = None
    relative: Annotated[float, Field(ge=-0.5, le=0.5)] | None = None
    delta: Annotated[float, Field(ge=-2.0, le=2.0)] | None = None

    @model_validator(mode="after")
    def _check(self) -> IorShiftDefect:
        if (self.relative is None) == (self.delta is None):
            raise ValueError("relative: give exactly one of 'relative' (fraction) or 'delta' "
                             "(absolute)")
        return self


Defect = Annotated[
    BubbleDefect | AbsorberDefect | SurfaceCutDefect | ScratchDefect | IorShiftDefect,
    Field(discriminator="kind"),
]


# ----------------------------------------------------------------------------- pose, variation
class Pose(_Model):
    """Rigid placement of the part: tilt about x then y (degrees), then shift (mm)."""

    shift_mm: Vec3 = (0.0, 0.0, 0.0)
    tilt_deg: tuple[Angle, Angle] = (0.0, 0.0)


class Variation(_Model):
    """Seeded manufacturing variation, drawn by :meth:`Scene.instance` (Gaussian sigmas)."""

    radius_rel_sigma: NonNeg = 0.0  # relative sigma of every radius
    thickness_sigma_mm: NonNeg = 0.0
    ior_sigma: NonNeg = 0.0
    phase_sigma_deg: NonNeg = 0.0  # feature / undulation phase
    shift_sigma_mm: NonNeg = 0.0  # lateral placement (x, y)
    tilt_sigma_deg: NonNeg = 0.0


# ----------------------------------------------------------------------------- setups
class ScannerSetup(_Model):
    """Laser deflection scanner (4.4) or 4f light-field camera (``sampling: object_plane``)."""

    field_mm: Vec2 = (28.0, 28.0)  # width (x), height (y)
    spatial: tuple[Spatial, Spatial] = (64, 64)  # M lines (y), N points (x)
    angular: tuple[Bins, Bins] = (9, 9)  # J (y-tangent), K (x-tangent)
    max_angle_deg: Annotated[float, Field(gt=0, lt=80)] = 20.0
    beam_diameter_mm: Pos = 0.2
    rays_per_beam: Annotated[int, Field(ge=1, le=4096)] = 16
    fresnel: bool | Literal["reflect"] = False  # true: transmission loss; reflect: split
    sampling: Literal["beam", "object_plane"] = "beam"
    focus_z_mm: Coord = 0.0  # object_plane: plane of focus of the 4f camera
    #: Detector spot (soft binning): each ray's power spread over the bins as a Gaussian of
    #: σ in bins; 0 = hard binning. Left out of the dump while 0 (render keys stay).
    detector_spot_bins: Annotated[float, Field(ge=0, le=4)] = 0.0

    @model_serializer(mode="wrap")
    def _drop_unset_spot(self, handler):
        data = handler(self)
        if isinstance(data, dict) and data.get("detector_spot_bins", 1) == 0:
            del data["detector_spot_bins"]
        return data

    @model_validator(mode="after")
    def _check(self) -> ScannerSetup:
        if self.detector_spot_bins > 0 and self.sampling != "beam":
            raise ValueError("detector_spot_bins: the detector spot applies to the scanner "
                             "(sampling: beam) only")
        for key in ("spatial", "angular"):
            if min(getattr(self, key)) < 1:
                raise ValueError(f"{key}: every entry must be >= 1, got {getattr(self, key)}")
        if self.field_mm[0] <= 0 or self.field_mm[1] <= 0:
            raise ValueError("field_mm: both entries must be > 0")
        (m, n), (j, k) = self.spatial, self.angular
        if m * n * self.rays_per_beam > MAX_SCAN_RAYS:
            raise ValueError(f"spatial: {m}×{n} beams × {self.rays_per_beam} rays per beam = "
                             f"{m * n * self.rays_per_beam} rays exceeds the bound "
                             f"{MAX_SCAN_RAYS}; scan fewer points or trace fewer rays per beam")
        if m * n * j * k > MAX_MAP_VALUES:
            raise ValueError(f"spatial: {m}×{n}×{j}×{k} deflection-map values exceed the bound "
                             f"{MAX_MAP_VALUES}; scan fewer points or use fewer angular bins")
        return self


class CameraSetup(_Model):
    """Telecentric camera: H×W pixels, pixel pitch on the object, stop acceptance half-angle."""

    shape: tuple[Pixels, Pixels] = (64, 64)  # H, W
    pixel_mm: Pos = 0.4
    acceptance_deg: Annotated[float, Field(gt=0, lt=45)] = 1.0
    samples_per_pixel: Annotated[int, Field(ge=1, le=4096)] = 16
    fresnel: bool | Literal["reflect"] = False  # true: transmission loss; reflect: split

    @model_validator(mode="after")
    def _check(self) -> CameraSetup:
        if min(self.shape) < 1:
            raise ValueError(f"shape: both entries must be >= 1, got {self.shape}")
        h, w = self.shape
        if h * w * self.samples_per_pixel > MAX_CAMERA_RAYS:
            raise ValueError(f"shape: {h}×{w} pixels × {self.samples_per_pixel} samples = "
                             f"{h * w * self.samples_per_pixel} rays exceeds the bound "
                             f"{MAX_CAMERA_RAYS}; use fewer pixels or samples per pixel")
        return self


def _check_emitter_size(shape: tuple[int, int], key: str) -> None:
    if shape[0] * shape[1] > MAX_EMITTER_SIZE:
        raise ValueError(f"{key}: {shape[0]}×{shape[1]} emitter pixels exceed the bound "
                         f"{MAX_EMITTER_SIZE}; use a smaller display")


class AreaEmitter(_Model):
    """Diffuse area light (bright field) behind the part."""

    distance_mm: Pos = 30.0
    size_mm: Vec2 = (200.0, 200.0)
    cone_deg: Annotated[float, Field(gt=0, le=90)] = 80.0


class CollimatedEmitter(_Model):
    """Parallel emitter: light within ``cone_deg`` of the axis (5.2.2.1)."""

    distance_mm: Pos = 30.0
    size_mm: Vec2 = (200.0, 200.0)
    cone_deg: Annotated[float, Field(gt=0, le=90)] = 0.5


class DisplayEmitter(_Model):
    """Programmable display at a distance (4.5, 5.2.2.2); pixels emit into ``cone_deg``."""

    distance_mm: Pos = 30.0
    pixels: tuple[EmPixels, EmPixels] = (100, 100)  # rows (y), cols (x)
    pixel_mm: Pos = 0.3
    cone_deg: Annotated[float, Field(gt=0, le=90)] = 60.0

    @model_validator(mode="after")
    def _check(self) -> DisplayEmitter:
        _check_emitter_size(self.pixels, "pixels")
        return self


class SchlierenEmitter(_Model):
    """Display in the focal plane of a collimator (schlieren deflectometer, 4.3.2)."""

    distance_mm: Pos = 30.0  # part middle to the collimator lens
    focal_mm: Pos = 100.0
    aperture_mm: Pos = 60.0
    pixels: tuple[EmPixels, EmPixels] = (41, 41)
    pixel_mm: Pos = 1.0

    @model_validator(mode="after")
    def _check(self) -> SchlierenEmitter:
        _check_emitter_size(self.pixels, "pixels")
        return self


class LfgEmitter(_Model):
    """Light-field generator: microlens array over a display (Ch. 3.1, 5.2.2.3)."""

    distance_mm: Pos = 20.0  # part middle to the microlens array (Δ)
    lens_grid: tuple[Annotated[int, Field(ge=1, le=MAX_LENS_GRID)],
                     Annotated[int, Field(ge=1, le=MAX_LENS_GRID)]] = (60, 60)  # rows, cols
    pitch_mm: Pos = 0.65
    lens_diameter_mm: Pos = 0.645
    f_ml_mm: Pos = 3.0
    display: tuple[EmPixels, EmPixels] = (600, 600)  # V rows, U cols
    display_pixel_mm: Pos = 0.0645  # ~10 pixels per lens, not a whole number (3.3)
    display_offset_mm: Vec2 = (0.0, 0.0)  # display centre relative to the array centre
    rotation_deg: Angle = 0.0  # in-plane rotation of the array relative to the display
    tilt_deg: tuple[Angle, Angle] = (0.0, 0.0)  # whole generator about x then y
    crosstalk: Annotated[float, Field(ge=0, le=1)] = 0.0  # weight of neighbour-lens paths

    @model_validator(mode="after")
    def _check(self) -> LfgEmitter:
        _check_emitter_size(self.display, "display")
        return self


class DarkfieldSource(_Model):
    """One small dark-field source, placed on the sphere of ``distance_mm`` around the part.

    ``polar_deg`` is the angle from the camera's axis (+z): 0 on the camera side,
    90 beside the part, 180 straight behind it; ``azimuth_deg`` from +x towards +y.
    """

    polar_deg: Annotated[float, Field(ge=0, le=180)]
    azimuth_deg: Annotated[float, Field(ge=-360, le=360)] = 0.0


def _default_darkfield_sources() -> tuple[DarkfieldSource, ...]:
    # 20 sources as in the thesis's Purity setup (6.3.4): eight on the camera side at
    # 15° from the axis and six at 30° (they see the part's surface and ripple-zone
    # reflections), six behind it at 20° from the axis, outside what the telecentric
    # camera sees through a weakly refracting part (they light the volume for forward
    # scattering: a true dark field); azimuths interleaved between the rings.
    rings = ((15.0, 8, 0.0), (30.0, 6, 30.0), (160.0, 6, 0.0))
    return tuple(DarkfieldSource(polar_deg=polar, azimuth_deg=off + k * 360.0 / count)
                 for polar, count, off in rings for k in range(count))


class DarkfieldEmitter(_Model):
    """C small dark-field sources around the part, switched one at a time (thesis 6.3).

    Each source is a diffuse disk of ``source_radius_mm`` at ``distance_mm`` from
    the part's middle, facing it; the transport has one column per source.
    Defects scatter with the Henyey-Greenstein asymmetry ``scatter_g`` and
    strength ``scatter_gain`` (per-kind albedos in ``sim.render``).
    """

    distance_mm: Annotated[float, Field(gt=0, le=10000)] = 60.0
    source_radius_mm: Annotated[float, Field(gt=0, le=100)] = 4.0
    sources: Annotated[tuple[DarkfieldSource, ...], Field(min_length=1, max_length=32)] = \
        Field(default_factory=_default_darkfield_sources)
    scatter_g: Annotated[float, Field(ge=-0.95, le=0.95)] = 0.6
    scatter_gain: Annotated[float, Field(ge=0, le=1000)] = 1.0


class Emitters(_Model):
    # None: the default dark-field set. Left out of dumps while unset, so adding the
    # dark-field emitter changed no existing scene's hash or render cache key.
    darkfield: DarkfieldEmitter | None = None
    area: AreaEmitter = AreaEmitter()
    collimated: CollimatedEmitter = CollimatedEmitter()
    display: DisplayEmitter = DisplayEmitter()
    schlieren: SchlierenEmitter = SchlierenEmitter()
    lfg: LfgEmitter = LfgEmitter()

    @model_serializer(mode="wrap")
    def _drop_unset_darkfield(self, handler):
        data = handler(self)
        if isinstance(data, dict) and data.get("darkfield", 0) is None:
            del data["darkfield"]
        return data

    @property
    def darkfield_setup(self) -> DarkfieldEmitter:
        """The dark-field set in use (the default set when the scene names none)."""
        return self.darkfield if self.darkfield is not None else DarkfieldEmitter()


# ----------------------------------------------------------------------------- scene
class Scene(_Model):
    """One simulated part with its setups (frozen; see the module docstring)."""

    name: Name = "scene"
    description: Annotated[str, Field(max_length=4000)] = ""
    seed: Annotated[int, Field(ge=0, lt=1 << 63)] = 0
    instance_id: Annotated[int, Field(ge=0, lt=1 << 63)] | None = None  # set by Scene.instance
    object: Object = LensObject()
    pose: Pose = Pose()
    defects: Annotated[tuple[Defect, ...], Field(max_length=MAX_DEFECTS)] = ()
    variation: Variation = Variation()
    scanner: ScannerSetup = ScannerSetup()
    camera: CameraSetup = CameraSetup()
    emitters: Emitters = Emitters()

    @model_validator(mode="after")
    def _check(self) -> Scene:
        for i, d in enumerate(self.defects):
            if d.kind == "scratch" and self.object.kind not in ("plate", "lens", "freeform"):
                raise ValueError(f"defects.{i}: scratches need a lens, plate or freeform part")
        return self

    def hash(self) -> str:
        """Stable hex digest of the scene content (keys the render cache)."""
        text = json.dumps(self.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def defect_names(self) -> list[str]:
        """Names of the defects: the given ``name`` or ``<kind>-<index>``."""
        return [d.name or f"{d.kind}-{i}" for i, d in enumerate(self.defects)]

    def with_updates(self, **changes: Any) -> Scene:
        """A validated copy with top-level keys replaced (dicts merge into sub-models)."""
        data = self.model_dump(mode="python")
        for key, value in changes.items():
            if isinstance(value, BaseModel):
                value = value.model_dump(mode="python")
            if isinstance(value, dict) and isinstance(data.get(key), dict):
                data[key] = {**data[key], **value}
            else:
                data[key] = value
        return _validate(data, origin=self.name)

    def instance(self, k: int) -> Scene:
        """Part number ``k`` of a lot: the nominal scene with seeded manufacturing variation.

        The draw depends only on ``(seed, k)``, so the same ``k`` always gives the same part.
        The returned scene has zero variation and ``instance_id = k``.
        """
        if k < 0:
            raise ValueError(f"instance k={k} must be >= 0")
        rng = np.random.default_rng([self.seed, k])
        v = self.variation
        obj = self.object.model_dump(mode="python")

        def scale_radius(key: str) -> None:
            if obj.get(key) is not None:
                obj[key] = obj[key] * (1.0 + v.radius_rel_sigma * rng.standard_normal())

        for key in ("front_radius_mm", "back_radius_mm", "radius_mm", "base_radius_mm",
                    "outer_radius_mm"):
            scale_radius(key)
        for key in ("center_thickness_mm", "thickness_mm", "wall_thickness_mm"):
            if key in obj:
                obj[key] = max(1e-3, obj[key] + v.thickness_sigma_mm * rng.standard_normal())
        if obj["kind"] != "none":
            obj["ior"] = obj["ior"] + v.ior_sigma * rng.standard_normal()
        if "undulation" in obj:
            u = obj["undulation"]
            u["phase_deg"] = wrap_phase_deg(u["phase_deg"] + v.phase_sigma_deg
                                            * rng.standard_normal())
        for feat in obj.get("features", ()):
            feat["phase_deg"] = wrap_phase_deg(feat["phase_deg"] + v.phase_sigma_deg
                                               * rng.standard_normal())
        sx, sy, sz = self.pose.shift_mm
        tx, ty = self.pose.tilt_deg
        pose = {
            "shift_mm": (sx + v.shift_sigma_mm * rng.standard_normal(),
                         sy + v.shift_sigma_mm * rng.standard_normal(), sz),
            "tilt_deg": (tx + v.tilt_sigma_deg * rng.standard_normal(),
                         ty + v.tilt_sigma_deg * rng.standard_normal()),
        }
        data = self.model_dump(mode="python")
        data.update(object=obj, pose=pose, variation={}, instance_id=k)
        return _validate(data, origin=f"{self.name}[{k}]")


def _format_errors(err: ValidationError, origin: str) -> SceneError:
    lines = []
    first_key = None
    for e in err.errors():
        # Drop discriminator tags (e.g. 'lens') from the key path.
        loc = [str(p) for p in e["loc"] if not (isinstance(p, str) and p in _KIND_TAGS)]
        key = ".".join(loc) or "<scene>"
        msg = e["msg"].removeprefix("Value error, ")
        # model-level checks start their message with the offending field: move it to the key
        sub = re.match(r"^([a-z_][a-z0-9_.]*): (.*)$", msg, re.S)
        if sub:
            key = f"{key}.{sub.group(1)}" if key != "<scene>" else sub.group(1)
            msg = sub.group(2)
        if e["type"] == "extra_forbidden":
            msg = "unknown key (see config/scenes/README.md for the keys)"
        first_key = first_key or key
        lines.append(f"{key}: {msg}")
    text = f"invalid scene {origin!r}: " + "; ".join(lines)
    return SceneError(text, key=first_key)


_KIND_TAGS = {"none", "lens", "plate", "cylinder", "vial", "freeform", "bubble", "absorber",
              "surface_cut", "scratch", "ior_shift", "ripple", "prisms"}


def _validate(data: Any, *, origin: str) -> Scene:
    if not isinstance(data, dict):
        raise SceneError(f"invalid scene {origin!r}: the top level must be a mapping, "
                         f"got {type(data).__name__}", key="<scene>")
    try:
        return Scene.model_validate(data)
    except ValidationError as err:
        raise _format_errors(err, origin) from None


#: A scene name as the API takes it: a file stem in the scenes folder, no path.
SCENE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}")


def scene_file(name: str, folder: Path | None = None) -> Path:
    """The file of the scene called ``name`` in ``folder`` (default ``config/scenes``).

    ``name`` is a name, never a path: letters, digits, ``_ . -`` (an optional
    ``.yaml`` suffix), no ``..``, no separator; the file must be a regular file of at
    most ``MAX_SCENE_FILE_BYTES``.

    Raises
    ------
    SceneError
        (a ``ValueError``) for a name that is not a plain name or names no scene file.
    """
    folder = Path(folder) if folder is not None else SCENES_DIR
    stem = name.removesuffix(".yaml") if isinstance(name, str) else name
    if not isinstance(stem, str) or not SCENE_NAME.fullmatch(stem) or ".." in stem:
        raise SceneError(f"scene name {str(name)[:80]!r} is not a plain name: use letters, "
                         "digits and '_.-' (a scene file in the scenes folder) or send the "
                         "scene inline as an object", key="<name>")
    path = folder / f"{stem}.yaml"
    if not path.is_file():
        raise SceneError(f"no scene named {stem!r} in {folder}", key="<file>")
    _check_file_size(path)
    return path


def _check_file_size(path: Path) -> None:
    try:
        st = path.stat()
    except OSError as exc:
        raise SceneError(f"scene file {str(path)!r} cannot be read: {exc}", key="<file>") from None
    if not stat.S_ISREG(st.st_mode):
        raise SceneError(f"scene file {str(path)!r} is not a regular file", key="<file>")
    if st.st_size > MAX_SCENE_FILE_BYTES:
        raise SceneError(f"scene file {str(path)!r} has {st.st_size} bytes, more than the "
                         f"bound of {MAX_SCENE_FILE_BYTES}", key="<file>")


def load_scene(source: str | Path | dict | Scene) -> Scene:
    """Load and validate a scene.

    Parameters
    ----------
    source : str, Path, dict or Scene
        A path to a YAML file, the name of a scene in ``config/scenes`` (with or
        without ``.yaml``), YAML text, a dict, or an existing :class:`Scene`.

    Returns
    -------
    Scene
        The validated, frozen scene.

    Raises
    ------
    SceneError
        (a ``ValueError``) naming the bad key and the reason, or the missing file.
    """
    if isinstance(source, Scene):
        return source
    if isinstance(source, dict):
        return _validate(source, origin=str(source.get("name", "<dict>")))
    if isinstance(source, Path) or (isinstance(source, str) and "\n" not in source
                                     and (source.endswith((".yaml", ".yml")) or "/" in source
                                          or (SCENES_DIR / f"{source}.yaml").exists())):
        path = Path(source)
        if not path.exists() and (SCENES_DIR / path.name).exists():
            path = SCENES_DIR / path.name
        if not path.exists() and (SCENES_DIR / f"{source}.yaml").exists():
            path = SCENES_DIR / f"{source}.yaml"
        if not path.exists():
            raise SceneError(f"scene file {str(source)!r} not found (looked in the working "
                             f"directory and {SCENES_DIR})", key="<file>")
        _check_file_size(path)
        text = path.read_text()
        origin = path.name
    elif isinstance(source, str):
        if len(source) > MAX_SCENE_FILE_BYTES:
            raise SceneError(f"scene text of {len(source)} characters is longer than the "
                             f"bound of {MAX_SCENE_FILE_BYTES}", key="<yaml>")
        text = source
        origin = "<yaml>"
    else:
        raise SceneError(f"scene source must be a path, YAML text or a dict, got "
                         f"{type(source).__name__}", key="<scene>")
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise SceneError(f"invalid scene {origin!r}: YAML syntax error: {err}",
                         key="<yaml>") from None
    if data is None:
        data = {}
    return _validate(data, origin=origin)

"""The benchmark suite: which parts, which methods with which speed settings, which sweeps.

A suite is one YAML file under ``config/bench/`` (see ``config/bench/README.md``).
It groups parts into *families*: one defect-free part type with seeded
manufacturing variation (``good``, a scene of ``config/scenes``), from whose
lot the thresholds are taught (``teach_parts``) and the false-reject rate is
measured on other parts of the same lot (``lot_parts``), plus the defective
parts of that type (``parts``), each a scene name or a scene *derived* from one
(``base`` plus replaced top-level keys, e.g. other ``defects``). *Variants* are
the methods with their speed settings (angular and spatial resolution through
the recipe's ``acquisition``, ``precision`` of the gradient kernel), and
*sweeps* are the stability perturbations.

Design choice: the suite is data, validated by pydantic, so a full and a quick
suite differ only in sizes and counts, never in code; a variant names a method
of the station's registry and builds an ordinary :class:`station.inspection.recipes.Recipe`,
so what is evaluated is exactly what the station runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, model_validator

from sim.scene import Scene, load_scene

__all__ = [
    "SUITES_DIR",
    "Family",
    "NoiseModel",
    "PartSpec",
    "Suite",
    "Sweep",
    "ThresholdChoice",
    "Variant",
    "load_suite",
]

SUITES_DIR = Path(__file__).resolve().parents[2] / "config" / "bench"
SCENES_DIR = Path(__file__).resolve().parents[2] / "config" / "scenes"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class NoiseModel(_Model):
    """Acquisition noise, added to the noise-free renders exactly as the simulated devices do.

    ``scanner``: keyword arguments of :func:`sim.devices.scanner.acquire_counts` (shot noise
    from ``full_well_e``, Gaussian ``read_noise_counts``, sinusoidal ``laser_drift`` over
    the lines, ``bit_depth`` ADC). ``psd_noise_scale``: the PSD's mean tangents get
    Gaussian noise of σ = scale · tan(α_max) / √(full_well_e · I), I the received power
    fraction (a shot-noise-limited lateral-effect PSD with the scanner's photon budget).
    """

    bit_depth: int = Field(12, ge=8, le=16)
    full_well_e: float = Field(20_000.0, gt=0)
    read_noise_counts: float = Field(1.5, ge=0)
    laser_drift: float = Field(0.01, ge=0, lt=1)
    psd_noise_scale: float = Field(1.0, ge=0)

    def scanner_kwargs(self) -> dict[str, float]:
        return {"bit_depth": self.bit_depth, "full_well_e": self.full_well_e,
                "read_noise_counts": self.read_noise_counts, "laser_drift": self.laser_drift}

    def describe(self) -> str:
        return (f"scanner: Poisson shot noise at {self.full_well_e:g} e⁻ full well, "
                f"Gaussian read noise {self.read_noise_counts:g} counts, "
                f"{100 * self.laser_drift:g} % sinusoidal laser drift over the lines, "
                f"{self.bit_depth}-bit ADC (sim.devices.scanner.acquire_counts); "
                f"PSD: Gaussian σ = {self.psd_noise_scale:g}·tan(α_max)/√({self.full_well_e:g}·I)")


class ThresholdChoice(_Model):
    """How a variant's recipe thresholds the score image.

    ``taught-max``: a fixed threshold = ``margin`` × the highest score seen inside the
    inspectable mask of the taught defect-free parts (one number, so it moves with
    nothing and is blind to nothing the good parts did not show). ``sigma``: the
    station's taught per-pixel (or global) mean + k·σ. ``mad``: the part's own robust
    median + k·MAD. ``fixed``: ``value``.
    """

    strategy: Literal["taught-max", "sigma", "mad", "fixed"] = "taught-max"
    margin: float = Field(1.25, gt=1)
    k: float = Field(8.0, gt=0)
    per_pixel: bool = True
    dilate_px: int = Field(1, ge=0, le=10)
    value: float | None = None


class Variant(_Model):
    """One method with its speed settings; ``label`` names it in tables and charts."""

    label: str
    method: str
    acquisition: dict[str, Any] = Field(default_factory=dict)
    precision: Literal["float32", "float64"] = "float32"
    threshold: ThresholdChoice | None = None
    edge_margin_mm: float | None = None
    families: tuple[str, ...] = ()  # empty: every family


class PartSpec(_Model):
    """A defective part: a scene name, or ``base`` with top-level keys replaced."""

    scene: str | None = None
    base: str | None = None
    name: str | None = None
    changes: dict[str, Any] = Field(default_factory=dict)
    #: scanner acquisition keys for this part only (e.g. more ``rays_per_beam`` so a beam
    #: averages over many grains of a rough scratch, as a real beam does)
    scanner: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _one(self) -> PartSpec:
        if (self.scene is None) == (self.base is None):
            raise ValueError("a part has exactly one of 'scene' or 'base' (with 'changes')")
        if self.base is not None and not self.name:
            raise ValueError(f"a part derived from {self.base!r} needs a 'name'")
        return self

    def load(self) -> Scene:
        if self.scene is not None:
            return load_scene(_scene_path(self.scene))
        changes = dict(self.changes)
        changes["name"] = self.name
        assert self.base is not None  # a part is either a scene or a base with changes
        return load_scene(_scene_path(self.base)).with_updates(**changes)

    @property
    def label(self) -> str:
        return self.name or str(self.scene)


class Family(_Model):
    """One part type: its defect-free lot and its defective parts."""

    name: str
    good: str
    #: top-level keys replaced in ``good`` (e.g. ``defects: []`` to make a defective
    #: example scene the defect-free part type)
    good_changes: dict[str, Any] = Field(default_factory=dict)
    teach_parts: int = Field(4, ge=2, le=200)
    lot_parts: int = Field(8, ge=1, le=1000)
    parts: tuple[PartSpec, ...] = ()
    scanner: dict[str, Any] = Field(default_factory=dict)
    camera: dict[str, Any] = Field(default_factory=dict)
    #: design features masked out of the judged area, as the recipe's ``masks.exclude``
    #: (``{circle_mm: [x, y, r]}`` or ``{rect_mm: [x0, y0, x1, y1]}``), thesis Fig. 6.6
    exclude: tuple[dict[str, Any], ...] = ()

    def good_scene(self) -> Scene:
        scene = load_scene(_scene_path(self.good))
        if self.good_changes:
            scene = scene.with_updates(**{"name": f"{scene.name}-good", **self.good_changes})
        return scene


class Sweep(_Model):
    """One stability perturbation over ``values``, applied to a family's lot and ``part``.

    ``parameter``: ``shift_x_mm`` (lateral placement), ``shift_z_mm`` (axial), ``tilt_deg``
    (about x), ``ior_rel`` (relative index change of the whole part), ``variation_scale``
    (manufacturing variation × value), ``noise_scale`` (photon budget ÷ value², so noise
    × value), ``laser_drift`` (relative amplitude), ``defect_radius_mm`` (size of the
    ``part``'s defects), ``placement`` (the line's combined placement: each part — the
    teach lot where re-taught, the judged lot and the defective part — at its own random
    shift, uniform within ±value·``placement_mm`` in x and y, and tilt, uniform within
    ±value·``placement_deg`` about x and y, drawn from the part's index: value 1 is the
    full scatter), ``teach_parts`` (the lot size n the recipe is taught on: re-taught on
    the first n good parts at every value; needs ``reteach``).

    ``reteach``: false (default) — the recipe stays taught on the nominal lot, so the sweep
    measures drift *since teaching*; true — for each value the recipe is prepared again on
    that value's good parts (a plant teaches on its own lot: a lot ×30 as varied as the
    example is another production, not a drift of this one), so the sweep measures whether
    the method still works on such a lot.

    ``scanner``: scanner acquisition keys for the whole sweep — teach, lot and part, at
    every value (e.g. a ``field_mm`` that holds a more varied lot, with ``spatial`` keeping
    the pitch); the sweep's recipe is taught on the nominal lot with them. Scanner methods
    only: a camera method's acquisition is not changed by them.
    """

    parameter: Literal["shift_x_mm", "shift_z_mm", "tilt_deg", "ior_rel", "variation_scale",
                       "noise_scale", "laser_drift", "defect_radius_mm", "placement",
                       "teach_parts"]
    family: str
    part: PartSpec
    values: tuple[float, ...]
    lot_parts: int = Field(4, ge=1, le=200)
    #: stability variants (labels) swept; empty: every stability variant of the family
    variants: tuple[str, ...] = ()
    reteach: bool = False
    scanner: dict[str, Any] = Field(default_factory=dict)
    #: the ``placement`` sweep's scatter at value 1: shift (mm, each of x and y) and tilt
    #: (degrees, about each of x and y)
    placement_mm: float = Field(2.0, ge=0, le=50)
    placement_deg: float = Field(5.0, ge=0, le=45)

    @model_validator(mode="after")
    def _lot_size(self) -> Sweep:
        if self.parameter == "teach_parts":
            if not self.reteach:
                raise ValueError("a teach_parts sweep re-teaches at every value: set "
                                 "reteach: true")
            if any(v != int(v) or not 2 <= v <= 200 for v in self.values):
                raise ValueError(f"teach_parts values must be whole numbers in [2, 200], "
                                 f"got {list(self.values)}")
        return self


def scanner_label(scanner: dict[str, Any]) -> str:
    """A sweep's scanner keys in words, e.g. ``field 30×40 mm, 120×90 samples``."""
    parts = []
    for key, value in scanner.items():
        v = "×".join(f"{x:g}" for x in value) if isinstance(value, (list, tuple)) else f"{value}"
        parts.append({"field_mm": f"field {v} mm", "spatial": f"{v} samples"}.get(key,
                                                                                  f"{key} {v}"))
    return ", ".join(parts)


def sweep_label(sweep: dict[str, Any]) -> str:
    """A stability result's sweep in words (tables and chart titles), e.g.
    ``variation_scale, re-taught, field 30×40 mm, 120×90 samples``."""
    return (sweep["parameter"] + (", re-taught" if sweep.get("reteach") else "")
            + (f", {scanner_label(sweep['scanner'])}" if sweep.get("scanner") else ""))


class Suite(_Model):
    name: str
    description: str = ""
    seed: int = 0
    noise: NoiseModel = NoiseModel()
    #: recipe ``acquisition`` defaults of the scanner methods and of the camera methods
    scanner: dict[str, Any] = Field(default_factory=dict)
    camera: dict[str, Any] = Field(default_factory=dict)
    threshold: ThresholdChoice = ThresholdChoice()
    edge_margin_mm: float = Field(0.5, ge=0)
    min_area_px: int = Field(2, ge=1)
    families: tuple[Family, ...]
    variants: tuple[Variant, ...]
    sweeps: tuple[Sweep, ...] = ()
    stability_variants: tuple[str, ...] = ()  # labels; empty: every variant
    roc_points: int = Field(200, ge=10, le=5000)

    @model_validator(mode="after")
    def _refs(self) -> Suite:
        names = {f.name for f in self.families}
        if len(names) != len(self.families):
            raise ValueError("family names must be unique")
        labels = [v.label for v in self.variants]
        if len(set(labels)) != len(labels):
            raise ValueError("variant labels must be unique")
        for v in self.variants:
            unknown = set(v.families) - names
            if unknown:
                raise ValueError(f"variant {v.label!r} names unknown families {sorted(unknown)}")
        for s in self.sweeps:
            if s.family not in names:
                raise ValueError(f"sweep {s.parameter!r} names unknown family {s.family!r}")
        unknown = set(self.stability_variants) - set(labels)
        if unknown:
            raise ValueError(f"stability_variants names unknown variants {sorted(unknown)}")
        swept = set(self.stability_variants or labels)
        for s in self.sweeps:
            unknown = set(s.variants) - swept
            if unknown:
                raise ValueError(f"sweep {s.parameter!r} on {s.family!r} names variants that "
                                 f"are not stability variants: {sorted(unknown)}")
        return self

    def family(self, name: str) -> Family:
        return next(f for f in self.families if f.name == name)

    def variants_for(self, family: str) -> list[Variant]:
        return [v for v in self.variants if not v.families or family in v.families]


def _scene_path(name: str) -> Path | str:
    path = SCENES_DIR / f"{name.removesuffix('.yaml')}.yaml"
    return path if path.is_file() else name


def load_suite(source: str | Path) -> Suite:
    """A suite by name (``config/bench/<name>.yaml``) or path.

    Raises
    ------
    ValueError
        Naming the file and what is wrong with it.
    """
    path = Path(source)
    if not path.is_file():
        path = SUITES_DIR / f"{str(source).removesuffix('.yaml')}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in SUITES_DIR.glob("*.yaml"))
        raise ValueError(f"no benchmark suite {str(source)!r}; known suites: {known}")
    try:
        return Suite.model_validate(yaml.safe_load(path.read_text()) or {})
    except Exception as exc:
        raise ValueError(f"benchmark suite {path}: {exc}") from exc

"""Recipes: what to inspect and how to judge it, loaded from ``config/recipes/*.yaml``.

A recipe names its method (the ``station inspect`` names), the acquisition
parameters, the threshold strategy, masks of design features, the ISO 10110
tolerance, and what teaching needs (a reference part, N defect-free parts).
The YAML files are the shipped defaults; changes made through the API are
versioned in the results store (every version kept, every change audited), so
a result always names the exact recipe version that judged it.

Design choice: one validated pydantic model, frozen; an edit makes a new
version rather than mutating the old one, so a job already queued keeps the
recipe it was started with.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_serializer,
    model_validator,
)

from station.inspection import error_rate
from station.inspection import tolerance as iso
from station.inspection.quality import QualitySpec
from station.inspection.specs import MaskSpec, OpticsSpec, Region, RegistrationSpec, TeachSpec

__all__ = ["MaskSpec", "OpticsSpec", "Recipe", "Region", "RegistrationSpec", "TeachSpec",
           "ThresholdSpec", "load_recipe_dir"]

RECIPE_ID = r"^[a-z0-9][a-z0-9_.-]{0,63}$"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ThresholdSpec(_Model):
    """How the score image becomes a defect mask.

    * ``fixed``: score > ``value``.
    * ``sigma``: score > mean + ``k``·σ of the taught defect-free parts (per pixel, or
      global when ``per_pixel`` is false); needs teaching.
    * ``mad``: score > median + ``k``·1.4826·MAD of the part's own inspectable pixels
      (robust, needs no teaching, but blind to the difference between a good part's own
      structure — a lens's bin-crossing rings in CMD — and a defect: use ``sigma``
      for structured parts).

    A recipe that teaches good parts and names no threshold gets ``sigma`` (k = 6, per
    pixel); one that teaches nothing gets ``mad``.
    """

    strategy: Literal["fixed", "sigma", "mad"] = "mad"
    value: float | None = None
    k: float = Field(8.0, gt=0)
    per_pixel: bool = False
    floor: float = Field(0.0, ge=0, description="absolute minimum threshold (score units)")
    sigma_floor_factor: float = Field(
        1.0, ge=0,
        description="sigma: no pixel's taught σ is taken below this multiple of the typical "
        "(median) taught σ over the judged pixels — a σ from a few parts scatters, and "
        "pixels still by chance in teaching would fire on noise; 0 turns it off",
    )
    sigma_floor: float = Field(
        0.0, ge=0, description="sigma: absolute minimum of each pixel's σ (score units)")
    dilate_px: int = Field(
        1, ge=0, le=10,
        description="sigma per pixel: take the largest taught threshold within this many "
        "pixels, so a part placed a fraction of a pixel off does not light up its edges",
    )
    noise_tolerance: float = Field(
        0.0, ge=0,
        description="sigma: when the part's acquisition noise (the high-pass σ of its "
        "residual from the taught mean) exceeds this multiple of the taught level, the "
        "variation model is widened by the part's own residual offset and spread "
        "(σ² = σ_taught² + Δσ²) and the result carries a warning. 0 (the default) keeps "
        "the model as taught and only reports the level: the estimate also reads a "
        "registration residual as noise (a gob 4 mm off the taught place measured 7.6×, "
        "and widened 15× its defects went unfound), so widening is an opt-in (1.5 is "
        "the value measured against 2-8× noise) for a station whose parts register well",
    )

    false_reject_rate: float | None = Field(
        None, ge=1e-9, le=0.5, allow_inf_nan=False, description="sigma, instead of k: the "
        "per-part false-reject rate the limit is derived for (station.inspection.error_rate)")
    max_k: float = Field(12.0, gt=1, le=100, allow_inf_nan=False, description="with "
                         "false_reject_rate: the coarsest multiplier of σ accepted; a smaller "
                         "teach lot is refused at prepare, naming the lot size it needs")
    pool_px: int = Field(2, ge=0, le=10, description="with false_reject_rate: each σ is at "
                         "least the RMS σ of its (2·pool_px + 1)² neighbourhood")
    placement_modes: int = Field(
        0, ge=0, le=6, description="sigma: at most this many placement modes (what tilt, "
        "axial shift and sub-sample placement do to a good part's score, taught from the "
        "lot and fitted to each part: station.inspection.modes); as many as stand out of "
        "the lot's noise, at most (n − 1) // 3. 0 (the default): none — measured: on a "
        "lens taught across the line's placement more small defects are found at the same "
        "false-reject rate, on the gob's flickering bin-crossing lines more good parts are "
        "rejected (docs/error-rates.md)")
    @model_serializer(mode="wrap")
    def _drop_unset_rate(self, handler):  # unset: stored bodies (versions) stay as they were
        data, rate_keys = handler(self), ("false_reject_rate", "max_k", "pool_px")
        if not isinstance(data, dict):
            return data
        if not self.placement_modes:
            data = {k: v for k, v in data.items() if k != "placement_modes"}
        return {k: v for k, v in data.items() if k not in rate_keys} \
            if self.false_reject_rate is None else data

    @model_validator(mode="before")
    @classmethod
    def _rate_means_sigma(cls, data: Any) -> Any:  # a stated rate is a taught per-pixel limit
        if isinstance(data, dict) and data.get("false_reject_rate") is not None:
            data = {"strategy": "sigma", "per_pixel": True, **data}
        return data

    @model_validator(mode="after")
    def _value_for_fixed(self) -> ThresholdSpec:
        if self.strategy == "fixed" and self.value is None:
            raise ValueError("threshold strategy 'fixed' needs 'value'")
        if self.false_reject_rate and (self.strategy, self.per_pixel) != ("sigma", True):
            raise ValueError("false_reject_rate needs strategy 'sigma' with per_pixel true")
        return self


class Recipe(_Model):
    id: str = Field(pattern=RECIPE_ID)
    method: str
    description: str = ""
    version: int = Field(1, ge=1)
    acquisition: dict[str, Any] = Field(default_factory=dict)
    threshold: ThresholdSpec = ThresholdSpec()
    masks: MaskSpec = MaskSpec()
    tolerance: tuple[str, ...] = ("1/1×0.1",)
    min_grade_fraction: float = Field(0.0, ge=0, lt=1)
    min_area_px: int = Field(2, ge=1)
    teach: TeachSpec = TeachSpec()
    registration: RegistrationSpec = RegistrationSpec()
    optics: OpticsSpec = OpticsSpec()
    quality: QualitySpec = QualitySpec()  # the gate (station.inspection.quality)
    #: The method's parsed ``acquisition`` (``station.inspection.params``), set at validation.
    _params: Any = PrivateAttr(None)
    _params_key: Any = PrivateAttr(None)

    @model_serializer(mode="wrap")
    def _drop_default_quality(self, handler):  # default: stored bodies stay as they were
        data = handler(self)
        return {k: v for k, v in data.items() if k != "quality"} \
            if isinstance(data, dict) and self.quality == QualitySpec() else data

    @model_validator(mode="before")
    @classmethod
    def _default_threshold(cls, data: Any) -> Any:
        # A recipe that teaches good parts but names no threshold is judged against them
        # (taught per-pixel k·σ): the part's own k·MAD takes every structure of a good part
        # (a lens's bin-crossing rings) for a defect. Without teaching, k·MAD stays.
        if not isinstance(data, dict) or data.get("threshold") is not None:
            return data
        teach = data.get("teach") or {}
        if isinstance(teach, TeachSpec):
            teach = teach.model_dump()
        if not isinstance(teach, dict):
            return data
        n = max(len(teach.get("parts") or ()), int(teach.get("n_parts") or 0))
        if n >= 2:
            data = {**data, "threshold": {"strategy": "sigma", "k": 6.0, "per_pixel": True}}
        return data

    @field_validator("tolerance", mode="before")
    @classmethod
    def _tolerance_list(cls, v: Any) -> Any:
        return (v,) if isinstance(v, str) else v

    @field_validator("tolerance")
    @classmethod
    def _tolerance_valid(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        iso.parse(list(v))
        return v

    @field_validator("method")
    @classmethod
    def _method_known(cls, v: str) -> str:
        from station.inspection.methods import method_names

        if v not in method_names():
            raise ValueError(f"unknown method {v!r}; known methods: {method_names()}")
        return v

    @model_validator(mode="after")
    def _acquisition_valid(self) -> Recipe:
        # The acquisition block is the method's typed parameters: an unknown or
        # out-of-range key is an error naming its path (acquisition.<key>...).
        self._params = self._parse_params()
        self._params_key = (self.method, id(self.acquisition))
        return self

    def _parse_params(self) -> Any:
        from station.inspection.methods import method_params
        from station.inspection.params import prefixed

        try:
            return method_params(self.method).model_validate(self.acquisition)
        except ValidationError as exc:
            raise prefixed(exc, "acquisition", title=f"Recipe {self.id!r}") from None

    @property
    def params(self) -> Any:
        """The method's ``Params`` parsed from ``acquisition`` (a ``MethodParams``)."""
        if self._params is None or self._params_key != (self.method, id(self.acquisition)):
            # model_copy(update=...) skips validation: parse the copy's own block.
            self._params = self._parse_params()
            self._params_key = (self.method, id(self.acquisition))
        return self._params

    @property
    def iso_tolerance(self) -> iso.Tolerance:
        return iso.parse(list(self.tolerance), min_grade_fraction=self.min_grade_fraction)

    @property
    def needs_teach(self) -> bool:
        from station.inspection.methods import get_method

        return get_method(self.method).needs_teach or self.threshold.strategy == "sigma"

    def public(self) -> dict[str, Any]:
        return self.model_dump(mode="json")


def load_recipe_dir(path: Path) -> dict[str, Recipe]:
    """Every ``*.yaml`` recipe in ``path``; the file stem must equal the recipe ``id``.

    Raises
    ------
    ValueError
        Naming the file and the field that is wrong.
    """
    out: dict[str, Recipe] = {}
    if not path.is_dir():
        return out
    for file in sorted(path.glob("*.yaml")):
        try:
            data = yaml.safe_load(file.read_text()) or {}
            data.setdefault("id", file.stem)
            recipe = Recipe.model_validate(data)
        except Exception as exc:  # yaml or validation error: name the file
            raise ValueError(f"recipe file {file}: {exc}") from exc
        if recipe.id != file.stem:
            raise ValueError(f"recipe file {file}: id {recipe.id!r} differs from the file name")
        out[recipe.id] = recipe
    return out


class RecipeBook:
    """The recipes in force, their versions, and what each has been taught.

    Versions live in the store: a YAML file is imported as a new version when its
    content changed since it was last imported (so editing a file works), and an
    edit through the API makes a new version audited with its old and new body.
    The taught data of ``(recipe, version)`` is one ``.npz`` under ``var/taught/``;
    a recipe is prepared when the file for its current version exists.
    """

    def __init__(self, store: Any, recipes_dir: Path) -> None:
        self.store = store
        self.recipes_dir = Path(recipes_dir)
        self.recipes: dict[str, Recipe] = {}
        self._taught: dict[str, dict[str, Any]] = {}
        #: recipe id → {"state": idle|preparing|failed, "done", "total", "text", "error"}
        self.progress: dict[str, dict[str, Any]] = {}

    def load(self) -> None:
        files = load_recipe_dir(self.recipes_dir)
        stored = self.store.latest_recipes()
        for rid, recipe in files.items():
            body = recipe.model_dump(mode="json", exclude={"version"})
            imported = [v for v in self.store.recipe_versions(rid)
                        if v["created_by"] == "config-file"]
            if not imported or _strip(imported[-1]["body"]) != body:
                version = max([v["version"] for v in self.store.recipe_versions(rid)] or [0]) + 1
                new = recipe.model_copy(update={"version": version})
                self.store.save_recipe_version(rid, version, new.model_dump(mode="json"),
                                               "config-file")
                old = stored.get(rid)
                self.store.audit("config-file", "recipe.import", rid, old,
                                 new.model_dump(mode="json"))
                stored[rid] = new.model_dump(mode="json")
        for rid, body in stored.items():
            try:
                self.recipes[rid] = Recipe.model_validate(body)
            except Exception as exc:  # a method removed since: keep the station running
                self.progress[rid] = {"state": "invalid", "error": str(exc)}

    def get(self, rid: str) -> Recipe:
        from station.errors import NotFoundError

        try:
            return self.recipes[rid]
        except KeyError:
            raise NotFoundError(f"unknown recipe {rid!r}", device="recipes",
                                hint=f"known recipes: {sorted(self.recipes)}") from None

    def put(self, body: dict[str, Any], who: str) -> Recipe:
        """Validate ``body`` and make it the next version of its recipe (audited)."""
        rid = body.get("id")
        old = self.recipes.get(rid) if isinstance(rid, str) else None
        version = max([v["version"] for v in self.store.recipe_versions(rid)] or [0]) + 1 \
            if isinstance(rid, str) else 1
        recipe = Recipe.model_validate({**body, "version": version})
        self.store.save_recipe_version(recipe.id, version, recipe.model_dump(mode="json"), who)
        self.store.audit(who, "recipe.update" if old else "recipe.create", recipe.id,
                         old.model_dump(mode="json") if old else None,
                         recipe.model_dump(mode="json"))
        self.recipes[recipe.id] = recipe
        return recipe

    def taught_path(self, recipe: Recipe) -> Path:
        return Path(self.store.taught_dir) / f"{recipe.id}-v{recipe.version}.npz"

    def is_prepared(self, rid: str) -> bool:
        recipe = self.recipes.get(rid)
        return recipe is not None and self.taught_path(recipe).is_file()

    def any_prepared(self) -> bool:
        return any(self.is_prepared(r) for r in self.recipes)

    def taught(self, recipe: Recipe) -> dict[str, Any]:
        import numpy as np

        key = f"{recipe.id}-v{recipe.version}"
        if key not in self._taught:
            with np.load(self.taught_path(recipe)) as data:
                self._taught[key] = {k: data[k] for k in data.files}
        return self._taught[key]

    def save_taught(self, recipe: Recipe, taught: dict[str, Any]) -> None:
        import os

        import numpy as np

        path = self.taught_path(recipe)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            np.savez(f, **taught)
        os.replace(tmp, path)
        self._taught[f"{recipe.id}-v{recipe.version}"] = dict(taught)

    def unprepare(self, rid: str) -> bool:
        """Forget what ``rid``'s current version was taught; True when it was prepared."""
        recipe = self.get(rid)
        path = self.taught_path(recipe)
        existed = path.is_file()
        path.unlink(missing_ok=True)
        self._taught.pop(f"{recipe.id}-v{recipe.version}", None)
        self.progress[rid] = {"state": "idle"}
        return existed

    def summary(self, rid: str) -> dict[str, Any]:
        from station.inspection.methods import get_method

        r = self.recipes[rid]
        return {
            "id": r.id,
            "method": r.method,
            "version": r.version,
            "description": r.description,
            "is_prepared": self.is_prepared(rid),
            "needs_teach": r.needs_teach,
            "prepare": self.progress.get(rid, {"state": "idle"}),
            # What the recipe is for, so a screen can pick the one matching the part on
            # the bench: the scene names its teach step uses (without "#k"), and the
            # device kinds its method drives.
            "parts": sorted({str(n).split("#", 1)[0] for n in
                             (*r.teach.parts, r.teach.reference, r.teach.signal_sample) if n}),
            "devices": list(get_method(r.method).devices),
            **error_rate.summary(self.taught(r) if self.is_prepared(rid) else None),
        }


def _strip(body: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in body.items() if k != "version"}

"""Typed recipe parameters: the base every method's ``Params`` model derives from.

A recipe's ``acquisition`` block is the parameters of its method. Each method class
declares them as a pydantic model (``Params: ClassVar[type[MethodParams]]``) with
bounds on every number — sample counts, bins, rays, images, exposure, timeouts — that
keep one job within what a station of 24 GiB can hold (two acquisitions in memory:
one being processed, the next acquired meanwhile). The recipe is validated against it
when it is loaded (a start-up error naming the file and the key path) and when it is
saved (``PUT /api/v1/recipes/{id}`` answers 422 naming the key path); ``acquire`` and
``process`` then read the parsed object (``ScanParams.of(recipe)``), never the dict.

Design choice: the recipe keeps the ``acquisition`` mapping exactly as written (its
JSON shape and stored versions do not change); the parsed parameters ride along as a
private attribute of the frozen recipe, computed once at validation.
"""

from __future__ import annotations

from typing import Annotated, Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError
from pydantic_core import InitErrorDetails

__all__ = [
    "Angle",
    "Bins",
    "Exposure",
    "MethodParams",
    "NoParams",
    "Pitch",
    "Samples",
    "Timeout",
    "prefixed",
]

#: Most bytes of raw data one acquisition may hold (2 GiB): with the float copies that
#: processing makes and a second part acquired meanwhile, a job stays well inside 24 GiB.
MAX_RAW_BYTES = 2 << 30

#: Laser positions per scan axis (lines M, points N) or camera-side samples.
Samples = Annotated[int, Field(ge=3, le=2048)]
#: Angle bins per axis (J, K) or display blocks per axis.
Bins = Annotated[int, Field(ge=1, le=64)]
#: Exposure of one frame or one laser position, µs (up to 10 s).
Exposure = Annotated[float, Field(gt=0, le=1e7)]
#: Per-step timeouts, s (at most an hour).
Timeout = Annotated[float, Field(gt=0, le=3600)]
#: A pitch or diameter on the object or the display, mm.
Pitch = Annotated[float, Field(gt=0, le=100)]
#: A deflection half-angle, degrees.
Angle = Annotated[float, Field(gt=0, lt=80)]

P = TypeVar("P", bound="MethodParams")


class MethodParams(BaseModel):
    """Base of every method's ``Params``: frozen, unknown keys refused."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    @classmethod
    def of(cls: type[P], recipe: Any) -> P:
        """The parsed parameters of ``recipe`` (parsed once, when it was validated).

        An object that is not a validated :class:`station.inspection.recipes.Recipe` (a stand-in
        with an ``acquisition`` mapping) is parsed here.
        """
        params = getattr(recipe, "params", None)
        if isinstance(params, cls):
            return params
        return cls.model_validate(dict(getattr(recipe, "acquisition", {}) or {}))

    @classmethod
    def from_recipe(cls: type[P], acquisition: dict[str, Any]) -> P:
        """Parse an ``acquisition`` mapping (a ``ValueError`` naming the key on bad input)."""
        return cls.model_validate(dict(acquisition))


class NoParams(MethodParams):
    """For methods without acquisition parameters: any key is refused."""


def prefixed(exc: ValidationError, *prefix: str | int, title: str = "Recipe") -> ValidationError:
    """``exc`` with every error's location under ``prefix`` (e.g. ``("acquisition",)``)."""
    details: list[InitErrorDetails] = []
    for err in exc.errors():
        detail: dict[str, Any] = {"type": err["type"], "loc": (*prefix, *err["loc"]),
                                  "input": err.get("input")}
        if "ctx" in err:
            detail["ctx"] = err["ctx"]
        details.append(detail)  # type: ignore[arg-type]
    return ValidationError.from_exception_data(title, details)

"""The parts of a recipe that say where and how a part is looked at — the judged region and
masks, the teach lot, registration and lens metrology — each a frozen pydantic model with
``extra="forbid"``; :class:`station.inspection.recipes.Recipe` composes them (and re-exports
them, so ``from station.inspection.recipes import MaskSpec`` keeps working)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_serializer, model_validator

__all__ = ["MaskSpec", "OpticsSpec", "Region", "RegistrationSpec", "TeachSpec"]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Region(_Model):
    """A design feature to exclude (mm): circle ``[x, y, r]`` or rect ``[x0, y0, x1, y1]``."""

    circle_mm: tuple[float, float, float] | None = None
    rect_mm: tuple[float, float, float, float] | None = None

    @model_validator(mode="after")
    def _one_shape(self) -> Region:
        if (self.circle_mm is None) == (self.rect_mm is None):
            raise ValueError("a mask region has exactly one of 'circle_mm' or 'rect_mm'")
        if self.circle_mm is not None and self.circle_mm[2] <= 0:
            raise ValueError(f"circle radius must be > 0 mm, got {self.circle_mm[2]}")
        return self


class MaskSpec(_Model):
    """Which pixels are judged: the part (found per part) shrunk by ``edge_margin_mm``
    so its outline — an intense edge in every light-field image — is not a defect,
    minus the ``exclude`` regions (design features).

    ``part`` sets the outline: ``auto`` (the method finds it in each acquisition),
    ``field`` (the whole field: a part that fills it) or a region in mm
    (``{circle_mm: [x, y, r]}``, ``{rect_mm: [x0, y0, x1, y1]}``) for parts the data
    cannot outline (e.g. a pane without visible edges in the field)."""

    object_only: bool = True
    edge_margin_mm: float = Field(0.5, ge=0)
    exclude: tuple[Region, ...] = ()
    part: Literal["auto", "field"] | Region = "auto"


class TeachSpec(_Model):
    """What preparing the recipe acquires.

    ``reference``: scene of a defect-free reference part (simulator mode) for methods
    that compare against one; ``parts``: scenes of defect-free parts for statistics
    (simulator mode; on hardware the operator presents ``n_parts`` parts in turn);
    ``signal_sample``: the part with artificial defects ``fusion-snr`` learns the
    channels' sensitivity from (simulator mode: a scene; on hardware it is asked for).
    """

    reference: str | None = None
    parts: tuple[str, ...] = ()
    n_parts: int = Field(0, ge=0, le=1000)
    #: fusion-snr: the signal sample (a part with artificial defects on a known grid).
    signal_sample: str | None = Field(None, max_length=200)

    @model_serializer(mode="wrap")
    def _drop_unset_signal_sample(self, handler):
        # Left out while unset: stored recipe bodies (their versions) stay as they were.
        data = handler(self)
        if isinstance(data, dict) and data.get("signal_sample", 0) is None:
            del data["signal_sample"]
        return data


class RegistrationSpec(_Model):
    """Registration of a recipe taught on good parts (:mod:`station.inspection.registration`): each
    part's pose is estimated from its outline and the taught images and design features
    move with it. A part shifted more than ``capture_mm`` or rotated more than
    ``capture_deg`` from the taught position is NOK "misplaced"; one whose outline lies
    outside ``spread_k`` standard deviations of the taught lot's (at least a band 1.5
    samples wide all round it) is NOK "wrong part type". ``scale``: the part's size is
    registered too (along its principal axes)."""

    enabled: bool = True
    scale: bool = Field(
        True, description="also register the part's size along its principal axes (a lot "
        "whose parts differ in size: the score's structure scales with the part); a size "
        "change that moves the outline's ends by less than a sample is left alone")
    capture_mm: float = Field(5.0, gt=0, le=1000)
    capture_deg: float = Field(10.0, ge=0, le=180)
    spread_k: float = Field(4.0, gt=0, le=100)
    subsample: bool = Field(
        False, description="register to a fraction of a sample: each part's pose refined "
        "from the structure inside its outline, the teach lot's scores and the taught mean "
        "moved by interpolation, the taught σ and maximum by the nearest sample (a dilated "
        "threshold) or as their maximum over the sub-sample neighbourhood "
        "(pipeline.register.subsample_envelope); false (default): nearest-sample moves of "
        "the outline's pose (the second release). Opt-in: interpolating a score whose "
        "structure is finer than a sample raises the taught σ between its rings "
        "(docs/design.md)")


class OpticsSpec(_Model):
    """Lens metrology from the mean-deflection field (:mod:`station.inspection.lens`).

    ``enabled``: fit f, decentration and prism per part (scanner methods). The nominal
    focal length is ``focal_mm`` or, unset, the median of the teach lot's; a part whose
    focal length differs by more than ``focal_tol_pct`` % (its power by as much) is NOK
    with a power reason and no defect list, as is one decentred by more than
    ``decenter_tol_mm`` (unset: not judged). ``degree``: the fit's polynomial degree (unset:
    5 on a PSD field, 3 on a deflection map's split beams, which sample it on fewer lines).
    A deflection map's beams are read exactly only with ``acquisition.beam_diameter_mm``
    known; without it the bin-edge crossings alone give f to about half a sample."""

    enabled: bool = False
    focal_mm: float | None = Field(None, gt=0, le=1e5)
    focal_tol_pct: float = Field(1.0, gt=0, le=100)
    decenter_tol_mm: float | None = Field(None, gt=0, le=100)
    degree: int | None = Field(None, ge=1, le=7)

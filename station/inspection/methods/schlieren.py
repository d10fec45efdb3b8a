"""Schlieren deflectometer method ``schlieren-cmd`` (thesis 4.3.2, 6.1).

A display in the focal plane of a collimating lens (driven through the
generator protocol, :class:`drivers.lfg.LfgClient`; in the simulator the
``schlieren`` emitter) tilts the illumination; the telecentric camera keeps
only light leaving the part parallel to the axis. One image per angle bin, or
Hadamard-multiplexed images demultiplexed per camera pixel, give the
deflection map a[m, n, j, k] (:mod:`pipeline.schlieren`), which feeds the same
CMD gradient as the laser scanner (:func:`pipeline.gradient.deflection_gradient`).

Recipe ``acquisition`` keys (all optional): those of
:class:`station.inspection.methods.camera.CameraParams` plus ``angular`` [J, K] (default
[9, 9]), ``max_angle_deg`` (default 8), ``collimator_focal_mm`` (f_L, default
100), ``display_pixel_mm`` (default 1.0), ``multiplex`` (default true),
``distance`` ("cmd", "emd" or "euclidean").

Design choices: every display pixel whose tangent falls into an angle bin is lit
for that bin (:func:`pipeline.schlieren.illumination_bins`), so the bins are
illuminated whole — one pixel per bin would sample the tangents sparsely and miss
deflections between the lit pixels. The map is normalised by the brightest
undeflected signal of the free field around the part (99.5th percentile of the
centre-bin image), so it holds fractions of a beam like the scanner's and the
same recipe thresholds mean the same.
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from station.inspection.methods.base import (
    Acquisition,
    MethodContext,
    Processed,
    Untaught,
    register,
)
from station.inspection.methods.camera_io import (
    CameraParams,
    open_camera,
    open_lfg,
    pattern_acquisition,
)
from station.inspection.params import Angle, Bins, Pitch

__all__ = ["SchlierenCmdMethod", "SchlierenParams"]

#: Most images one schlieren series may take.
MAX_IMAGES = 1023


class SchlierenParams(CameraParams):
    """Acquisition keys of ``schlieren-cmd``: the camera's plus the angle bins and optics.

    A ``SchlierenParams`` is a :class:`CameraParams` too.
    """

    angular: tuple[Bins, Bins] = (9, 9)
    max_angle_deg: Angle = 8.0
    collimator_focal_mm: Annotated[float, Field(gt=0, le=10_000)] = 100.0
    display_pixel_mm: Pitch = 1.0
    multiplex: bool = True
    distance: Literal["cmd", "emd", "euclidean"] = "cmd"

    @model_validator(mode="after")
    def _bounded_series(self) -> SchlierenParams:
        n = self.angular[0] * self.angular[1]
        if n > MAX_IMAGES:
            raise ValueError(f"angular {list(self.angular)} needs {n} bins, more than "
                             f"{MAX_IMAGES} images; use fewer bins")
        return self

    @classmethod
    def from_recipe(  # type: ignore[override]
        cls, acquisition: dict[str, Any]
    ) -> tuple[SchlierenParams, SchlierenParams]:
        """``(schlieren, camera)`` parameters of an ``acquisition`` mapping (one object twice)."""
        p = cls.model_validate(dict(acquisition))
        return p, p


@register
class SchlierenCmdMethod(Untaught):
    name: ClassVar[str] = "schlieren-cmd"
    devices: ClassVar[tuple[str, ...]] = ("camera", "lfg")
    Params: ClassVar[type[SchlierenParams]] = SchlierenParams

    async def acquire(self, ctx: MethodContext, recipe: Any) -> Acquisition:
        from pipeline import multiplex as mx
        from pipeline import schlieren as sch

        sp = cp = SchlierenParams.of(recipe)
        cam = await open_camera(ctx, cp, "schlieren")
        lfg = await open_lfg(ctx)
        display = tuple(lfg.info.display)
        # Every display pixel of an angle bin is lit, so the bin is illuminated whole.
        labels = sch.illumination_bins(sp.angular, sp.max_angle_deg, sch.Collimator.centred(
            sp.collimator_focal_mm, sp.display_pixel_mm, display))
        n_src = sp.angular[0] * sp.angular[1]
        patterns = mx.multiplex_patterns(n_src) if sp.multiplex else np.eye(n_src, dtype=bool)
        return await pattern_acquisition(
            cam, lfg, cp, (np.isin(labels, np.flatnonzero(row)) for row in patterns),
            {"angular": list(sp.angular), "max_angle_deg": sp.max_angle_deg,
             "multiplex": sp.multiplex})

    def process(self, acq: Acquisition, taught: dict, recipe: Any) -> Processed:
        from pipeline import schlieren as sch
        from pipeline.gradient import deflection_gradient

        sp = SchlierenParams.of(recipe)
        images, dark = acq.data["images"], acq.data["dark"]
        j_n, k_n = sp.angular
        if sp.multiplex:
            raw = sch.deflection_map_multiplexed(images, sp.angular, dark=dark, mirror=True)
        else:
            raw = sch.deflection_map(images.reshape(j_n, k_n, *images.shape[1:]), dark=dark)
        # Fractions of a whole beam: the free field around the part passes the
        # undeflected bin with its full signal.
        full = float(np.percentile(raw[:, :, j_n // 2, k_n // 2], 99.5))
        a = raw / max(full, 1e-6)
        score = deflection_gradient(a, distance=sp.distance)
        intensity = a.sum(axis=(2, 3))
        straight = a[:, :, j_n // 2, k_n // 2]
        from pipeline.part import part_mask

        mask = part_mask(straight >= 0.9)
        reason = None if mask.any() else "no part found in the field"
        return Processed(score=score, x_mm=acq.x_mm, y_mm=acq.y_mm, mask=mask, reason=reason,
                         images={"intensity": intensity}, reach_px=1)

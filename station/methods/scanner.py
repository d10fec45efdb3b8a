"""Laser deflection scanner methods: ``cmd``, ``emd``, ``euclidean`` (deflection maps,
thesis 6.1) and ``psd`` (mean deflection from the position-sensitive detector, 6.2).

Acquisition goes through the real drivers — :class:`drivers.scanner.ScannerDevice`
for the deflection map (M, N, J, K) and :class:`drivers.psd.PsdDevice` for the PSD
means (M, N, 2) — whether the devices are hardware or the bench's simulators.

Recipe ``acquisition`` keys (all optional): ``spatial`` [M, N] (lines × points),
``field_mm`` [width, height], ``angular`` [J, K], ``max_angle_deg``, ``exposure_us``,
``rays_per_beam`` and ``beam_diameter_mm`` (simulator optics), ``timeout_s``,
``background_fraction`` (see :func:`part_mask`).

Design choice: the part's outline is found per part from the data itself, not
from a taught mask, so a shifted part is still masked right: where the beam
passes the bench undisturbed (almost all power in the undeflected bin, or a
near-zero mean deflection for the PSD) and that region touches the field's
border, it is background; everything it encloses is the part. The recipe's
``edge_margin_mm`` then keeps the outline — a strong edge in every light-field
image — from being judged as a defect.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, ClassVar

import cv2
import numpy as np

from drivers.errors import DeviceConfigError
from station.methods.base import Acquisition, MethodContext, Processed, Progress, register

__all__ = ["CmdMethod", "EmdMethod", "EuclideanMethod", "PsdMethod", "ScanParams", "part_mask"]


@dataclass(frozen=True)
class ScanParams:
    spatial: tuple[int, int] = (128, 128)
    field_mm: tuple[float, float] = (28.0, 28.0)
    angular: tuple[int, int] | None = None
    max_angle_deg: float | None = None
    exposure_us: float = 10.0
    rays_per_beam: int | None = None
    beam_diameter_mm: float | None = None
    timeout_s: float = 120.0
    background_fraction: float = 0.9
    background_tan: float = 0.01

    @classmethod
    def from_recipe(cls, acquisition: dict[str, Any]) -> ScanParams:
        known = set(cls.__dataclass_fields__)
        unknown = set(acquisition) - known
        if unknown:
            raise ValueError(f"unknown scanner acquisition keys {sorted(unknown)}; "
                             f"known: {sorted(known)}")
        kw = dict(acquisition)
        for key in ("spatial", "field_mm", "angular"):
            if kw.get(key) is not None:
                kw[key] = tuple(kw[key])
        p = cls(**kw)
        if len(p.spatial) != 2 or min(p.spatial) < 3:
            raise ValueError(f"spatial must be [M, N] with M, N >= 3, got {list(p.spatial)}")
        if min(p.field_mm) <= 0:
            raise ValueError(f"field_mm must be positive, got {list(p.field_mm)}")
        return p

    def grid_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """Sample centres (x_mm (N,), y_mm (M,)) of a field centred on the axis."""
        m, n = self.spatial
        w, h = self.field_mm
        x = -w / 2 + (np.arange(n) + 0.5) * w / n
        y = -h / 2 + (np.arange(m) + 0.5) * h / m
        return x, y

    def sim_setup(self) -> dict[str, Any]:
        return {"field_mm": self.field_mm, "angular": self.angular,
                "max_angle_deg": self.max_angle_deg, "rays_per_beam": self.rays_per_beam,
                "beam_diameter_mm": self.beam_diameter_mm}


def part_mask(background: np.ndarray) -> np.ndarray:
    """The part: every pixel not in a ``background`` region that touches the border.

    Parameters
    ----------
    background : ndarray of shape (M, N), bool
        Pixels where the light passed undisturbed.

    Returns
    -------
    ndarray of shape (M, N), bool
        All True when no background touches the border (the part fills the field).
    """
    _, labels = cv2.connectedComponents(background.astype(np.uint8), connectivity=4)
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    border = border[(border > 0)]
    if border.size == 0:
        return np.ones(background.shape, bool)
    return ~np.isin(labels, border)


async def _prepare_scan(ctx: MethodContext, p: ScanParams, *, psd: bool) -> Any:
    """Configure the scanner for ``p``; in simulator mode make the bench's optics match."""
    from drivers.scanner import ScanConfig

    scanner = ctx.device("scanner")
    m, n = p.spatial
    if ctx.bench is not None:
        await ctx.bench.prepare_scanner(m, n, **p.sim_setup())
        want = tuple(ctx.bench.last_render.angular)
        if scanner.info is None or tuple(scanner.info.angular) != want or (
            p.max_angle_deg is not None and scanner.info.max_angle_deg != p.max_angle_deg
        ):
            await scanner.connect(timeout_s=5.0)  # the simulated optics changed: re-read INFO
    elif scanner.info is None:
        await scanner.connect(timeout_s=5.0)
    info = scanner.info
    if p.angular is not None and tuple(info.angular) != tuple(p.angular):
        raise DeviceConfigError(
            f"recipe asks for {list(p.angular)} angular bins, the scanner has "
            f"{list(info.angular)}", device="scanner",
            hint="set acquisition.angular to the scanner's bins or leave it out")
    await scanner.configure(ScanConfig(lines=m, points=n, exposure_us=p.exposure_us, psd=psd))
    return scanner


class _DeflectionMapMethod:
    """Deflection map → :func:`pipeline.gradient.deflection_gradient` with ``distance``."""

    name: ClassVar[str]
    distance: ClassVar[str]
    scale_power: ClassVar[int]
    devices: ClassVar[tuple[str, ...]] = ("scanner",)
    needs_teach: ClassVar[bool] = False

    async def teach(self, ctx: MethodContext, recipe: Any, progress: Progress) -> dict:
        return {}

    async def acquire(self, ctx: MethodContext, recipe: Any) -> Acquisition:
        p = ScanParams.from_recipe(recipe.acquisition)
        t0 = time.perf_counter()
        scanner = await _prepare_scan(ctx, p, psd=False)
        t1 = time.perf_counter()
        counts = await scanner.scan(timeout_s=p.timeout_s)
        t2 = time.perf_counter()
        x, y = p.grid_mm()
        info = scanner.info
        return Acquisition(
            data={"deflection_map": counts}, x_mm=x, y_mm=y,
            meta={"bit_depth": info.bit_depth, "angular": list(info.angular),
                  "max_angle_deg": info.max_angle_deg, "exposure_us": p.exposure_us,
                  "serial": info.serial},
            # The scan streams its lines as they are measured: device time and wire
            # time overlap, so "transfer" is the whole streamed scan and "acquisition"
            # the set-up (optics, configure) before it.
            timings_s={"acquisition": t1 - t0, "transfer": t2 - t1},
        )

    def process(self, acq: Acquisition, taught: dict, recipe: Any) -> Processed:
        from pipeline.gradient import deflection_gradient

        p = ScanParams.from_recipe(recipe.acquisition)
        counts = acq.data["deflection_map"]
        full_scale = float((1 << int(acq.meta.get("bit_depth", 12))) - 1)
        # The gradient runs on the raw counts (no float copy of a 25 MB map); scores are then
        # rescaled to fractions of the beam power, so thresholds do not depend on the ADC:
        # the distance is homogeneous of degree ``scale_power`` in its inputs.
        score = deflection_gradient(counts, distance=self.distance)
        if self.scale_power:
            score *= np.float32(full_scale ** -self.scale_power)
        j, k = counts.shape[2] // 2, counts.shape[3] // 2
        # Full beam power: a high percentile of a subsample is as good as of all pixels,
        # at a sixteenth of the cost of summing a headlamp-size map.
        sample = counts[::4, ::4].sum(axis=(2, 3), dtype=np.uint32)
        reference = float(np.percentile(sample, 99))
        background = counts[:, :, j, k] >= p.background_fraction * max(reference, 1.0)
        mask = part_mask(background)
        reason = None if mask.any() else "no part found in the field"
        return Processed(score=score, x_mm=acq.x_mm, y_mm=acq.y_mm, mask=mask, reason=reason)


@register
class CmdMethod(_DeflectionMapMethod):
    name = "cmd"
    distance = "cmd"
    scale_power = 2  # CMD is a quadratic form in the histograms


@register
class EmdMethod(_DeflectionMapMethod):
    name = "emd"
    distance = "emd"
    scale_power = 0  # EMD compares normalised histograms


@register
class EuclideanMethod(_DeflectionMapMethod):
    name = "euclidean"
    distance = "euclidean"
    scale_power = 1


@register
class PsdMethod:
    """PSD means → :func:`pipeline.psd.jacobian_frobenius` (Eq. 6.21–6.25)."""

    name: ClassVar[str] = "psd"
    devices: ClassVar[tuple[str, ...]] = ("scanner", "psd")
    needs_teach: ClassVar[bool] = False

    async def teach(self, ctx: MethodContext, recipe: Any, progress: Progress) -> dict:
        return {}

    async def acquire(self, ctx: MethodContext, recipe: Any) -> Acquisition:
        p = ScanParams.from_recipe(recipe.acquisition)
        m, n = p.spatial
        psd = ctx.device("psd")
        t0 = time.perf_counter()
        scanner = await _prepare_scan(ctx, p, psd=True)
        await psd.arm(m, n)
        await scanner.scan(timeout_s=p.timeout_s)  # moves the laser; the PSD integrates
        t1 = time.perf_counter()
        means = await psd.read_means(m, n, timeout_s=p.timeout_s)
        t2 = time.perf_counter()
        x, y = p.grid_mm()
        return Acquisition(data={"psd": means}, x_mm=x, y_mm=y,
                           meta={"exposure_us": p.exposure_us},
                           timings_s={"acquisition": t1 - t0, "transfer": t2 - t1})

    def process(self, acq: Acquisition, taught: dict, recipe: Any) -> Processed:
        from pipeline.psd import jacobian_frobenius

        p = ScanParams.from_recipe(recipe.acquisition)
        w = np.asarray(acq.data["psd"], dtype=np.float32)
        score = jacobian_frobenius(w).astype(np.float32, copy=False)
        background = np.hypot(w[..., 0], w[..., 1]) <= p.background_tan
        mask = part_mask(background)
        reason = None if mask.any() else "no part found in the field"
        return Processed(score=score, x_mm=acq.x_mm, y_mm=acq.y_mm, mask=mask, reason=reason)

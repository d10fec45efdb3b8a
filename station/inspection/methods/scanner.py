"""Laser deflection scanner methods: ``cmd``, ``emd``, ``euclidean`` (deflection maps,
thesis 6.1) and ``psd`` (mean deflection from the position-sensitive detector, 6.2).

Acquisition goes through the real drivers — :class:`drivers.scanner.ScannerDevice`
for the deflection map (M, N, J, K) and :class:`drivers.psd.PsdDevice` for the PSD
means (M, N, 2) — whether the devices are hardware or the bench's simulators.

Recipe ``acquisition`` keys (all optional): ``spatial`` [M, N] (lines × points),
``field_mm`` [width, height], ``angular`` [J, K], ``max_angle_deg``, ``exposure_us``,
``rays_per_beam`` and ``beam_diameter_mm`` (simulator optics), ``timeout_s``, and the
part finder's ``part_k`` (robust σ), ``part_completion`` (``hull`` | ``fill``) and the
legacy fixed levels ``background_fraction`` / ``background_tan`` (see
:func:`pipeline.part.deflection_part_mask`, :func:`pipeline.part.psd_part_mask`).

Design choice: the part's outline is found per part from what the part does to the
beam *relative to the empty field*, not from a taught mask, so a shifted part is still
masked right. A sample is disturbed when its beam differs from a free-field beam by
more than ``part_k`` robust standard deviations of the data's own scatter: for the
deflection map, the fraction of the beam's power in the undeflected bin (a ratio within
one sample, so laser-power drift cancels) and the transmitted power relative to its own
line's free-field level (drift is per line); for the PSD, the mean deflection against
the PSD's noise (estimated from second differences, blind to smooth deflection). What
no measurement can see — a locally parallel, non-absorbing slab (a gob's central
column, a cover's flat zone, the middle of a door pane) sends the beam on as the empty
field does — is completed geometrically: by default the outline is the convex hull of
everything the part disturbs (right for lenses, plates, covers, gobs, vials);
``part_completion: fill`` only fills enclosed holes, for concave parts. A recipe may
instead give the outline outright (``masks.part``: ``field``, a circle or a rect), for
parts that fill the field. The deflection-map methods judge only where the whole beam —
and the beams of the four neighbours the gradient compares it with — lies on the part
(:func:`pipeline.part.beam_inside`, from ``beam_diameter_mm``; unknown: a point beam),
and the recipe's ``edge_margin_mm`` is measured from there and keeps the outline — a
strong edge in every light-field image — from being judged as a defect. Every score
here is a one-sample central-difference gradient (``Processed.reach_px = 1``): the
decide step grows the recipe's excluded zones by that reach.
"""

from __future__ import annotations

import asyncio
import time
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from drivers.errors import DeviceConfigError, DeviceFaultError
from pipeline.part import (
    beam_inside,
    deflection_part_mask,
    outline_from_disturbance,
    part_mask,
    psd_part_mask,
)
from station.inspection.methods.base import (
    Acquisition,
    MethodContext,
    Processed,
    Untaught,
    register,
)
from station.inspection.params import MAX_RAW_BYTES, Angle, Bins, MethodParams, Pitch, Samples

# The part finder lives in :mod:`pipeline.part`; its names stay importable from here.
__all__ = ["CmdMethod", "EmdMethod", "EuclideanMethod", "PsdMethod", "ScanParams",
           "beam_inside", "deflection_part_mask", "outline_from_disturbance", "part_mask",
           "psd_part_mask"]


class ScanParams(MethodParams):
    """Acquisition keys of the scanner methods (``cmd``, ``emd``, ``euclidean``, ``psd``)."""

    spatial: tuple[Samples, Samples] = (128, 128)
    field_mm: tuple[Annotated[float, Field(gt=0, le=1000)],
                    Annotated[float, Field(gt=0, le=1000)]] = (28.0, 28.0)
    angular: tuple[Bins, Bins] | None = None
    max_angle_deg: Angle | None = None
    exposure_us: Annotated[float, Field(gt=0, le=1e6)] = 10.0
    rays_per_beam: Annotated[int, Field(ge=1, le=4096)] | None = None
    beam_diameter_mm: Pitch | None = None
    timeout_s: Annotated[float, Field(gt=0, le=3600)] = 120.0
    #: Disturbed = more than this many robust σ from the free-field beam.
    part_k: Annotated[float, Field(gt=0, le=100)] = 6.0
    part_completion: Literal["hull", "fill"] = "hull"
    #: Legacy fixed levels (None: derived from the data): undeflected-bin fraction of the
    #: beam power above which a deflection-map sample is free; PSD tangent below which a
    #: PSD sample is free. When set they replace the data-derived level.
    background_fraction: Annotated[float, Field(ge=0, le=1)] | None = None
    background_tan: Annotated[float, Field(ge=0, le=10)] | None = None
    #: Where the PSD method reads the PSD's means: "auto" (the scanner's LINE stream
    #: when its INFO offers it, else Modbus), "stream" (required), "modbus" (always).
    psd_source: Literal["auto", "stream", "modbus"] = "auto"

    @model_validator(mode="after")
    def _fits_in_memory(self) -> ScanParams:
        if self.angular is not None:
            (m, n), (j, k) = self.spatial, self.angular
            raw = 2 * m * n * j * k  # uint16 counts
            if raw > MAX_RAW_BYTES:
                raise ValueError(
                    f"a {m}x{n}x{j}x{k} deflection map is {raw / 2**30:.1f} GiB, over the "
                    f"{MAX_RAW_BYTES / 2**30:.0f} GiB one acquisition may hold; scan fewer "
                    "points or bins")
        return self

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


async def _prepare_scan(ctx: MethodContext, p: ScanParams, *, psd: bool) -> Any:
    """Configure the scanner for ``p``; the fixture sets its optics (the simulator's) to match.

    With ``psd`` the scan triggers the PSD and, where the scanner's INFO offers it
    and ``p.psd_source`` allows, carries the PSD's means in its lines (no counts);
    otherwise the counts are left out where the scanner can (protocol 2) and the
    means are read over Modbus.
    """
    from drivers.scanner import ScanConfig

    scanner = ctx.device("scanner")
    m, n = p.spatial
    want = await ctx.fixture.prepare_scanner(m, n, **p.sim_setup())
    info = scanner.info
    optics_changed = want is not None and info is not None and (
        tuple(info.angular) != want
        or (p.max_angle_deg is not None and info.max_angle_deg != p.max_angle_deg))
    if info is None or optics_changed:
        await scanner.connect(timeout_s=5.0)  # not connected, or new optics: re-read INFO
    info = scanner.info
    if p.angular is not None and tuple(info.angular) != tuple(p.angular):
        raise DeviceConfigError(
            f"recipe asks for {list(p.angular)} angular bins, the scanner has "
            f"{list(info.angular)}", device="scanner",
            hint="set acquisition.angular to the scanner's bins or leave it out")
    stream, counts = False, True
    if psd:
        offered = bool(getattr(info, "psd_stream", False))
        if p.psd_source == "stream" and not offered:
            raise DeviceConfigError(
                f"recipe asks for psd_source 'stream', scanner {info.serial} offers no PSD "
                "stream (protocol 1, or no PSD on its DAQ)", device="scanner",
                hint="set acquisition.psd_source to 'auto' or 'modbus'")
        stream = offered and p.psd_source != "modbus"
        counts = getattr(info, "protocol", 1) < 2  # the PSD method needs no counts
    await scanner.configure(ScanConfig(lines=m, points=n, exposure_us=p.exposure_us, psd=psd,
                                       psd_stream=stream, counts=counts))
    return scanner


async def _check_psd_status(psd: Any) -> None:
    """After a streamed scan: the PSD's own fault bit (read over Modbus) still counts."""
    status = await psd.status()
    if status.fault:
        raise DeviceFaultError(
            f"PSD reports fault code {status.fault_code} after the scan", device="psd",
            hint="check the PSD and its trigger cable; re-arm and rescan")


async def _scan_and_read_modbus(scanner: Any, psd: Any, m: int, n: int,
                                timeout_s: float) -> np.ndarray:
    """Scan and read the PSD over Modbus at once (lines are read as the PSD's counter
    releases them). The first failure on either side stops both: the scan's laser goes
    off, the PSD is disarmed, and the error is raised."""
    scan = asyncio.ensure_future(scanner.scan_lines(timeout_s=timeout_s))
    read = asyncio.ensure_future(psd.read_means(m, n, timeout_s=timeout_s))
    try:
        done, _ = await asyncio.wait({scan, read}, return_when=asyncio.FIRST_EXCEPTION)
        for task in done:
            task.result()  # raise the first failure
        await scan
        return await read
    except BaseException:
        for task in (scan, read):
            task.cancel()
        await asyncio.gather(scan, read, return_exceptions=True)
        await asyncio.gather(scanner.stop(success=False), psd.stop(success=False),
                             return_exceptions=True)
        raise


def _beam_power(counts: np.ndarray, full_scale: float,
                mask: np.ndarray | None = None) -> dict[str, float]:
    """``{"beam_power": …}``: the median over the part's unclipped samples of each beam's
    summed counts, as a fraction of full scale (empty when fewer than a fifth of them are
    unclipped).

    A beam's power is conserved by deflection (every bin is summed), so over the part the
    median follows the laser, not the part's structure; a sample with a bin at full scale
    is only a lower bound and is left out — a free-field beam is often set to fill the
    ADC, so the part (``mask``; the whole field without one) is where the figure is.

    Parameters
    ----------
    counts : ndarray of shape (M, N, J, K)
    full_scale : float
    mask : ndarray of bool, shape (M, N), optional
    """
    c = np.asarray(counts)
    if c.ndim != 4 or c.size == 0 or full_scale <= 0:
        return {}
    sel = np.ones(c.shape[:2], bool) if mask is None else np.asarray(mask, bool)
    if sel.shape != c.shape[:2] or not sel.any():
        return {}
    total = c.sum(axis=(2, 3), dtype=np.float64)
    usable = sel & (c < full_scale).all(axis=(2, 3))
    if np.count_nonzero(usable) * 5 < np.count_nonzero(sel):
        return {}
    return {"beam_power": float(np.median(total[usable])) / float(full_scale)}


def _part(recipe: Any, shape: tuple[int, ...], find: Any) -> tuple[np.ndarray, str | None]:
    """The method's part mask and its reason: found by ``find()``, unless the recipe's
    ``masks.part`` gives the outline (then the decide step draws it on the whole field)."""
    given = getattr(getattr(recipe, "masks", None), "part", "auto")
    if given != "auto":
        return np.ones(shape, bool), None
    mask = find()
    return mask, (None if mask.any() else "no part found in the field")


class _DeflectionMapMethod(Untaught):
    """Deflection map → :func:`pipeline.gradient.deflection_gradient` with ``distance``."""

    name: ClassVar[str]
    distance: ClassVar[Literal["cmd", "emd", "euclidean"]]
    scale_power: ClassVar[int]
    devices: ClassVar[tuple[str, ...]] = ("scanner",)
    Params: ClassVar[type[ScanParams]] = ScanParams

    async def acquire(self, ctx: MethodContext, recipe: Any) -> Acquisition:
        p = ScanParams.of(recipe)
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

        p = ScanParams.of(recipe)
        counts = acq.data["deflection_map"]
        full_scale = float((1 << int(acq.meta.get("bit_depth", 12))) - 1)
        # The gradient runs on the raw counts (no float copy of a 25 MB map); scores are then
        # rescaled to fractions of the beam power, so thresholds do not depend on the ADC:
        # the distance is homogeneous of degree ``scale_power`` in its inputs.
        score = deflection_gradient(counts, distance=self.distance)
        if self.scale_power:
            score *= np.float32(full_scale ** -self.scale_power)
        # The judged outline is where the whole beam, and those of the four neighbours
        # the central-difference gradient compares it with, lie on the part: the recipe's
        # edge margin is measured from there, not from the ring of beams the rim cuts.
        mask, reason = _part(recipe, counts.shape[:2], lambda: beam_inside(
            deflection_part_mask(counts, k=p.part_k, completion=p.part_completion,
                                 free_fraction=p.background_fraction, full_scale=full_scale),
            acq.x_mm, acq.y_mm, p.beam_diameter_mm, reach_px=1))
        return Processed(score=score, x_mm=acq.x_mm, y_mm=acq.y_mm, mask=mask, reason=reason,
                         reach_px=1, beams=_map_beams(counts, acq, recipe, mask),
                         quality=_beam_power(counts, full_scale, mask))


def _map_beams(counts: np.ndarray, acq: Acquisition, recipe: Any,
               mask: np.ndarray) -> dict[str, np.ndarray]:
    """Per-beam centroid, power and spread (:mod:`station.inspection.lens`), and the map
    itself (no copy) with its detector range and beam diameter for the lens fit."""
    from pipeline.optics import beam_moments

    angle = float(acq.meta.get("max_angle_deg") or 0.0)
    if not 0.0 < angle < 90.0:
        return {}
    w, power, spread = beam_moments(counts, angle)
    beams = {"w": w, "power": power, "spread": spread, "map": counts,
             "max_angle_deg": np.asarray(angle)}
    diameter = ScanParams.of(recipe).beam_diameter_mm
    if diameter is not None:
        beams["beam_diameter_mm"] = np.asarray(float(diameter))
    return beams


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
class PsdMethod(Untaught):
    """PSD means → :func:`pipeline.psd.jacobian_frobenius` (Eq. 6.21–6.25)."""

    name: ClassVar[str] = "psd"
    devices: ClassVar[tuple[str, ...]] = ("scanner", "psd")
    Params: ClassVar[type[ScanParams]] = ScanParams

    async def acquire(self, ctx: MethodContext, recipe: Any) -> Acquisition:
        p = ScanParams.of(recipe)
        m, n = p.spatial
        psd = ctx.device("psd")
        t0 = time.perf_counter()
        scanner = await _prepare_scan(ctx, p, psd=True)
        await psd.arm(m, n)  # Modbus configures and arms the PSD on either path
        t1 = time.perf_counter()
        if scanner.config.psd_stream:
            means = (await scanner.scan_lines(timeout_s=p.timeout_s)).psd
            await _check_psd_status(psd)
        else:
            means = await _scan_and_read_modbus(scanner, psd, m, n, p.timeout_s)
        t2 = time.perf_counter()
        x, y = p.grid_mm()
        return Acquisition(data={"psd": means}, x_mm=x, y_mm=y,
                           meta={"exposure_us": p.exposure_us,
                                 "psd_source": "stream" if scanner.config.psd_stream
                                 else "modbus"},
                           timings_s={"acquisition": t1 - t0, "transfer": t2 - t1})

    def process(self, acq: Acquisition, taught: dict, recipe: Any) -> Processed:
        from pipeline.psd import jacobian_frobenius

        p = ScanParams.of(recipe)
        w = np.asarray(acq.data["psd"], dtype=np.float32)
        score = jacobian_frobenius(w).astype(np.float32, copy=False)
        mask, reason = _part(recipe, w.shape[:2], lambda: psd_part_mask(
            w, k=p.part_k, completion=p.part_completion, free_tan=p.background_tan))
        return Processed(score=score, x_mm=acq.x_mm, y_mm=acq.y_mm, mask=mask, reason=reason,
                         reach_px=1, beams={"w": w})

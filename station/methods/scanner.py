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
:func:`deflection_part_mask`, :func:`psd_part_mask`).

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
parts that fill the field. The recipe's ``edge_margin_mm`` then keeps the outline — a
strong edge in every light-field image — from being judged as a defect.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import cv2
import numpy as np
from scipy.ndimage import median_filter

from drivers.errors import DeviceConfigError, DeviceFaultError
from station.methods.base import Acquisition, MethodContext, Processed, Progress, register

__all__ = ["CmdMethod", "EmdMethod", "EuclideanMethod", "PsdMethod", "ScanParams",
           "deflection_part_mask", "outline_from_disturbance", "part_mask", "psd_part_mask"]

#: Scale of the median absolute deviation to σ for normal data.
_MAD_TO_SIGMA = 1.4826


PSD_SOURCES = ("auto", "stream", "modbus")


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
    #: Disturbed = more than this many robust σ from the free-field beam.
    part_k: float = 6.0
    part_completion: str = "hull"
    #: Legacy fixed levels (None: derived from the data): undeflected-bin fraction of the
    #: beam power above which a deflection-map sample is free; PSD tangent below which a
    #: PSD sample is free. When set they replace the data-derived level.
    background_fraction: float | None = None
    background_tan: float | None = None
    #: Where the PSD method reads the PSD's means: "auto" (the scanner's LINE stream
    #: when its INFO offers it, else Modbus), "stream" (required), "modbus" (always).
    psd_source: str = "auto"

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
        if p.part_completion not in ("hull", "fill"):
            raise ValueError(f"part_completion must be 'hull' or 'fill', got "
                             f"{p.part_completion!r}")
        if not p.part_k > 0:
            raise ValueError(f"part_k must be > 0 robust standard deviations, got {p.part_k}")
        if p.psd_source not in PSD_SOURCES:
            raise ValueError(f"psd_source must be one of {list(PSD_SOURCES)}, got "
                             f"{p.psd_source!r}")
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


def _robust(values: np.ndarray) -> tuple[float, float]:
    """Median and 1.4826·MAD (σ for normal data) of ``values``."""
    med = float(np.median(values))
    return med, _MAD_TO_SIGMA * float(np.median(np.abs(values - med)))


def outline_from_disturbance(
    disturbed: np.ndarray, *, completion: str = "hull", min_fraction: float = 0.01
) -> np.ndarray:
    """The part, from the samples where it visibly disturbs the beam.

    Parameters
    ----------
    disturbed : ndarray of shape (M, N), bool
        Samples whose beam differs from a free-field beam.
    completion : {"hull", "fill"}, optional
        ``hull``: the convex hull of the disturbed samples — it also covers what the part
        does not visibly disturb (flat, clear zones between visible ones, even where they
        reach the outline). ``fill``: every sample not in a free region that touches the
        field's border (:func:`part_mask`), for concave parts.
    min_fraction : float, optional
        Connected groups of disturbed samples smaller than this fraction of the largest
        are dropped first: stray specks (dust on the bench, a noise outlier) are no part.

    Returns
    -------
    ndarray of shape (M, N), bool
        All False when nothing is disturbed.
    """
    dist = np.asarray(disturbed, bool)
    if dist.ndim != 2:
        raise ValueError(f"disturbed: expected (M, N), got shape {dist.shape}")
    if completion not in ("hull", "fill"):
        raise ValueError(f"completion must be 'hull' or 'fill', got {completion!r}")
    n, labels, stats, _ = cv2.connectedComponentsWithStats(dist.astype(np.uint8), connectivity=8)
    if n < 2:
        return np.zeros(dist.shape, bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.zeros(n, bool)
    keep[1:] = areas >= min_fraction * areas.max()
    kept = keep[labels]
    if completion == "fill":
        return part_mask(~kept)
    ys, xs = np.nonzero(kept)
    hull = cv2.convexHull(np.column_stack([xs, ys]).astype(np.int32))
    out = np.zeros(dist.shape, np.uint8)
    cv2.fillConvexPoly(out, hull, 1)
    return out.astype(bool) | kept


def deflection_part_mask(
    counts: np.ndarray, *, k: float = 6.0, completion: str = "hull",
    free_fraction: float | None = None, full_scale: float | None = None,
) -> np.ndarray:
    """The part in a deflection map: where the beam is not a free-field beam.

    A sample's beam is free when (1) the share of its power in the undeflected bin is
    within ``k`` robust σ of the free field's share — a ratio inside one sample, so
    laser-power drift cancels — and (2) its total power is within ``k`` robust σ of its
    own line's free-field level (drift changes from line to line, not along one). Both
    levels and spreads come from the data (median and MAD over the samples that keep
    most of their power undeflected); a part that deflects every beam fills the field.

    Parameters
    ----------
    counts : ndarray of shape (M, N, J, K)
        Detector counts (or beam-power fractions); odd J, K, bin ``(J//2, K//2)``
        undeflected.
    k : float, optional
        Robust standard deviations from the free field that count as disturbed.
    completion : {"hull", "fill"}, optional
        See :func:`outline_from_disturbance`.
    free_fraction : float, optional
        Legacy fixed level: a sample is undeflected when at least this share of its
        power is in the undeflected bin (replaces the data-derived level (1)).
    full_scale : float, optional
        The ADC's full scale: a sample whose undeflected bin reaches it is clipped, so its
        power is only a lower bound — it is taken as transmitted and left out of the
        free-field statistics (its scatter is the clipping's, not the beam's).

    Returns
    -------
    ndarray of shape (M, N), bool
    """
    c = np.asarray(counts)
    if c.ndim != 4 or c.shape[2] % 2 == 0 or c.shape[3] % 2 == 0:
        raise ValueError(f"counts: expected (M, N, J, K) with odd J, K, got shape {c.shape}")
    m_lines = c.shape[0]
    power = c.sum(axis=(2, 3), dtype=np.float64)
    centre = c[:, :, c.shape[2] // 2, c.shape[3] // 2].astype(np.float64)
    share = np.divide(centre, power, out=np.zeros_like(power), where=power > 0)
    mostly_straight = share > 0.5
    if not mostly_straight.any():
        return np.ones(power.shape, bool)
    # Counts are quantised: no scatter is taken as smaller than one count.
    unit = 1.0 if c.dtype.kind in "iu" else 0.0
    one_count = unit / max(float(np.median(power[mostly_straight])), 1e-12)
    if free_fraction is None:
        s0, s_sigma = _robust(share[mostly_straight])
        straight = share >= s0 - k * max(s_sigma, one_count, 1e-9)
    else:
        straight = share >= free_fraction
    if not straight.any():
        return np.ones(power.shape, bool)
    # Free-field level per line: the laser's power drifts from line to line, not along
    # one. The relative scatter (shot noise) is one for the field, estimated over all
    # free samples; samples clipped at full scale are only a lower bound on the power.
    clipped = (centre >= full_scale if full_scale is not None
               else np.zeros(power.shape, bool))
    reference = straight & ~clipped
    if not reference.any():
        reference = straight
    level = np.full(m_lines, np.nan)
    for m in range(m_lines):
        free = power[m, reference[m]]
        if free.size >= 3:
            level[m] = np.median(free)
    known = np.flatnonzero(np.isfinite(level))
    if known.size == 0:
        level[:] = np.median(power[reference])
    else:
        level = np.interp(np.arange(m_lines), known, level[known])
    # Drift is slow over the lines; a line along a part's edge (beams half clipped, yet
    # undeflected) is an outlier among its neighbours: a running median over 5 lines.
    level = median_filter(level, size=min(5, m_lines), mode="nearest")
    rel = power / np.maximum(level, 1e-12)[:, None]
    t0, t_sigma = _robust(rel[reference])
    transmitted = (np.abs(rel - t0) <= k * max(t_sigma, one_count, 1e-9)) | clipped
    return outline_from_disturbance(~(straight & transmitted), completion=completion)


#: Φ⁻¹(0.625): the 25th percentile of |x| for x ~ N(0, 1).
_Q25_ABS_NORMAL = 0.31864


def psd_part_mask(
    w: np.ndarray, *, k: float = 6.0, completion: str = "hull", free_tan: float | None = None,
) -> np.ndarray:
    """The part in PSD means: where the mean deflection exceeds the PSD's noise.

    The noise σ is estimated from second differences along both axes (blind to the
    smooth deflection of a lens or a curved pane) by the 25th percentile of their
    magnitude, which stays right with up to three quarters of the samples on structure
    (ripples, prism rows); the free-field offset is the median of the samples within
    ``k``·σ of zero.

    Parameters
    ----------
    w : ndarray of shape (M, N, 2)
        Mean deflection tangents (x, y).
    k : float, optional
        Standard deviations of the noise that count as disturbed.
    completion : {"hull", "fill"}, optional
        See :func:`outline_from_disturbance`.
    free_tan : float, optional
        Legacy fixed level: free where the deflection's tangent is at most this.

    Returns
    -------
    ndarray of shape (M, N), bool
    """
    v = np.asarray(w, np.float64)
    if v.ndim != 3 or v.shape[2] != 2:
        raise ValueError(f"w: expected (M, N, 2), got shape {v.shape}")
    if free_tan is None:
        d2 = [v[:, :-2] - 2 * v[:, 1:-1] + v[:, 2:], v[:-2] - 2 * v[1:-1] + v[2:]]
        diffs = np.concatenate([np.abs(d).ravel() for d in d2])
        # Var(x₋ − 2x + x₊) = 6σ² for white noise.
        sigma = (float(np.percentile(diffs, 25)) / _Q25_ABS_NORMAL / np.sqrt(6.0)
                 if diffs.size else 0.0)
        level = k * sigma
    else:
        level = float(free_tan)
    near_zero = np.hypot(v[..., 0], v[..., 1]) <= level
    offset = np.median(v[near_zero], axis=0) if near_zero.any() else np.zeros(2)
    free = np.hypot(v[..., 0] - offset[0], v[..., 1] - offset[1]) <= level
    return outline_from_disturbance(~free, completion=completion)


async def _prepare_scan(ctx: MethodContext, p: ScanParams, *, psd: bool) -> Any:
    """Configure the scanner for ``p``; in simulator mode make the bench's optics match.

    With ``psd`` the scan triggers the PSD and, where the scanner's INFO offers it
    and ``p.psd_source`` allows, carries the PSD's means in its lines (no counts);
    otherwise the counts are left out where the scanner can (protocol 2) and the
    means are read over Modbus.
    """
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


def _part(recipe: Any, shape: tuple[int, ...], find: Any) -> tuple[np.ndarray, str | None]:
    """The method's part mask and its reason: found by ``find()``, unless the recipe's
    ``masks.part`` gives the outline (then the decide step draws it on the whole field)."""
    given = getattr(getattr(recipe, "masks", None), "part", "auto")
    if given != "auto":
        return np.ones(shape, bool), None
    mask = find()
    return mask, (None if mask.any() else "no part found in the field")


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
        mask, reason = _part(recipe, counts.shape[:2], lambda: deflection_part_mask(
            counts, k=p.part_k, completion=p.part_completion,
            free_fraction=p.background_fraction, full_scale=full_scale))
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

        p = ScanParams.from_recipe(recipe.acquisition)
        w = np.asarray(acq.data["psd"], dtype=np.float32)
        score = jacobian_frobenius(w).astype(np.float32, copy=False)
        mask, reason = _part(recipe, w.shape[:2], lambda: psd_part_mask(
            w, k=p.part_k, completion=p.part_completion, free_tan=p.background_tan))
        return Processed(score=score, x_mm=acq.x_mm, y_mm=acq.y_mm, mask=mask, reason=reason)

"""Dark-field image-fusion methods (thesis 6.3): ``darkfield``, ``fusion-noise``, ``fusion-snr``.

A telecentric camera and C small dark-field sources switched by an LED light
controller (:class:`drivers.light.LightController`). ``fusion-noise`` and
``fusion-snr`` acquire a C-channel series — one frame per source, the sources
switched one at a time through the controller while the camera is triggered
per channel — as one acquisition; ``darkfield`` takes one frame with every
source on (the conventional all-channel dark field, the thesis's baseline).

Teaching (``teach.parts`` / ``teach.n_parts`` good parts; for ``fusion-snr`` also
``teach.signal_sample``, a part with artificial defects on the recipe's
``signal_grid``) learns the noise component mu_hat with outlier rejection
(Eq. 6.32), the indicator v (6.33) and, for ``fusion-snr``, the SNR at the
grid's supports interpolated over the image (6.35-6.38); the normalised
fusion weights are stored packed (uint16, ``pipeline.fusion.pack_weights``),
so inspecting a part is one weighted sum (6.34 / 6.39).

Recipe ``acquisition`` keys (all optional): ``exposure_us``, ``pixel_format``,
``pixel_mm``, ``timeout_s`` (per frame), ``channels`` (controller channels used,
default all), ``intensity_pct`` (one value or one per channel), ``reflection_threshold``
(t of Eq. 6.33 as a fraction of the camera's full scale), ``guard_px`` (reflection
zones grown by this many pixels against misplacement), ``outlier_k`` (rejection width
of Eq. 6.32 in robust sigmas), ``signal_grid`` (``{center_mm: [x, y], pitch_mm: [px, py],
shape: [rows, cols]}``: the signal sample's defects), ``signal_radius_px`` /
``noise_radius_px`` (U_s, U_n of Eq. 6.35-6.36).

Registration (the thesis: the fusion is very sensitive to misalignment): teaching keeps
the good parts' all-channel image (``ref_image``: the channel sum of mu_hat, for
``darkfield`` the mean all-sources frame); each inspected part's lateral shift against
it is estimated by windowed phase correlation (``pipeline.fusion.estimate_shift``) on
its own all-channel image, and the taught weights and usable mask (and, in the decide
step, the taught per-pixel statistics) are moved to it by whole-sample (nearest) shifts.
The result's ``pose`` is ``{"shift_mm": [x, y], "rotation_deg": 0}``: the rotation is
not estimated (the phase correlation measures translation only; the fixture holds the
part's rotation). A part whose image does not correlate with the taught one
(``MIN_MATCH``), or lies beyond the recipe's ``registration.capture_mm``, is NOK
"misplaced: ...". ``registration.enabled: false`` turns it off (``pose: null``).
"""

from __future__ import annotations

import math
import time
from typing import Annotated, Any, ClassVar

import numpy as np
from pydantic import Field, model_validator

from station.inspection.methods.base import (
    Acquisition,
    MethodContext,
    Processed,
    Progress,
    Untaught,
    register,
)
from station.inspection.methods.camera_io import CameraSettings, open_camera
from station.inspection.params import Exposure, MethodParams, Pitch

__all__ = ["DarkfieldMethod", "FusionNoiseMethod", "FusionParams", "FusionSnrMethod",
           "SignalGrid"]

_MAX_GRID = 64  # signal-sample supports per side
#: Below this normalised cross-correlation with the taught all-channel image (at the
#: shift found) the part's image does not match the taught one: good parts of the lot
#: correlate at 0.8 - 1, unrelated images near 0.
MIN_MATCH = 0.5
#: Whole-sample shifts nearer than this to the estimated one are tried (the estimate of a
#: dark-field image's shift is biased by the reflections that do not move with the part);
#: a part at its taught place is not moved.
_AMBIGUOUS_PX = 0.75
_GridSide = Annotated[int, Field(ge=1, le=_MAX_GRID)]


class SignalGrid(MethodParams):
    """The signal sample's defects: a Cartesian grid (thesis 6.3.2.2)."""

    center_mm: tuple[float, float] = (0.0, 0.0)
    pitch_mm: tuple[Pitch, Pitch]
    shape: tuple[_GridSide, _GridSide]


class FusionParams(CameraSettings):
    """The recipe's ``acquisition`` block of the dark-field methods (see the module doc)."""

    exposure_us: Exposure = 8000.0
    pixel_mm: Pitch = 0.45
    channels: Annotated[tuple[Annotated[int, Field(ge=1, le=32)], ...],
                        Field(min_length=1, max_length=32)] | None = None
    intensity_pct: Annotated[float, Field(ge=0, le=100)] | Annotated[
        tuple[Annotated[float, Field(ge=0, le=100)], ...], Field(min_length=1, max_length=32)
    ] = 100.0
    reflection_threshold: Annotated[float, Field(gt=0, le=1)] = 0.01
    guard_px: Annotated[int, Field(ge=0, le=16)] = 1
    outlier_k: Annotated[float, Field(gt=0, le=100)] = 4.0
    signal_grid: SignalGrid | None = None
    signal_radius_px: Annotated[float, Field(gt=0, le=64)] = 1.5
    noise_radius_px: Annotated[float, Field(gt=0, le=64)] = 3.0

    @model_validator(mode="after")
    def _distinct_channels(self) -> FusionParams:
        if self.channels is not None and len(set(self.channels)) != len(self.channels):
            raise ValueError(f"channels must be distinct, got {list(self.channels)}")
        return self

    def grid_points_mm(self) -> np.ndarray:
        """(K, 2) [x, y] of the signal sample's defects from ``signal_grid``."""
        g = self.signal_grid
        assert g is not None
        (cx, cy), (px, py), (rows, cols) = g.center_mm, g.pitch_mm, g.shape
        xs = cx + (np.arange(cols) - (cols - 1) / 2) * px
        ys = cy + (np.arange(rows) - (rows - 1) / 2) * py
        xx, yy = np.meshgrid(xs, ys)
        return np.column_stack([xx.ravel(), yy.ravel()])

    def intensities(self, n: int) -> tuple[float, ...]:
        if isinstance(self.intensity_pct, tuple):
            if len(self.intensity_pct) != n:
                raise ValueError(f"intensity_pct has {len(self.intensity_pct)} values for "
                                 f"{n} channels")
            return self.intensity_pct
        return (float(self.intensity_pct),) * n


async def _devices(ctx: MethodContext, p: FusionParams) -> tuple[Any, Any]:
    """Camera (configured) and light controller (connected), the dark-field set prepared."""
    cam = await open_camera(ctx, p, "darkfield")
    light = ctx.device("light")
    if not light.connected:
        await light.connect(timeout_s=p.timeout_s)
    expected = ctx.fixture.expected_display()  # the simulator: (1, C) dark-field sources
    if expected is not None and expected.shape[0] == 1 and light.info.channels != expected.shape[1]:
        # the simulated controller was re-sized to the scene's dark-field set: re-read ID
        await light.connect(timeout_s=p.timeout_s)
    return cam, light


def _channels(p: FusionParams, light: Any) -> tuple[int, ...]:
    from drivers.errors import DeviceConfigError

    n = light.info.channels
    chans = p.channels or tuple(range(1, n + 1))
    if max(chans) > n:
        raise DeviceConfigError(f"recipe uses channel {max(chans)}, the controller has {n}",
                                device="light", hint="fix acquisition.channels")
    return chans


def _full_scale(cam: Any, p: FusionParams) -> float:
    info = getattr(cam, "info", None)
    bits = getattr(info, "bit_depth", None) or (8 if p.pixel_format == "Mono8" else 12)
    return float((1 << int(bits)) - 1)


async def acquire_series(ctx: MethodContext, p: FusionParams) -> Acquisition:
    """One C-channel acquisition: per channel, light exactly that source and snap a frame.

    The sources are dark before and after; on any fault the controller is made safe
    (all channels off) and the error names the device and the channel.
    """
    cam, light = await _devices(ctx, p)
    chans = _channels(p, light)
    for ch, pct in zip(chans, p.intensities(len(chans)), strict=True):
        await light.set_intensity(ch, pct)
    frames = []
    t0 = time.perf_counter()
    try:
        for ch in chans:
            await light.enable([ch])
            frames.append(await cam.snap(timeout_s=p.timeout_s))
        await light.all_off()
    except BaseException:
        await light.stop(success=False)
        raise
    t1 = time.perf_counter()
    series = np.stack(frames)
    x, y = p.grid_mm(series.shape[1:])
    meta = {"exposure_us": p.exposure_us, "channels": list(chans),
            "full_scale_dn": _full_scale(cam, p), "light": getattr(light.info, "model", None)}
    return Acquisition(data={"series": series}, x_mm=x, y_mm=y, meta=meta,
                       timings_s={"acquisition": t1 - t0, "transfer": 0.0})


def _normalised(acq: Acquisition, key: str) -> np.ndarray:
    full = float(acq.meta.get("full_scale_dn", 4095.0))
    return np.asarray(acq.data[key], np.float32) / np.float32(full)


def _supports_px(p: FusionParams, x_mm: np.ndarray, y_mm: np.ndarray) -> np.ndarray:
    """(K, 2) [row, col] of the signal grid on the camera's pixel grid (inside the image)."""
    from station.errors import TeachError

    if p.signal_grid is None:
        raise TeachError("fusion-snr needs acquisition.signal_grid (the signal sample's "
                         "defect grid)", device="recipes",
                         hint="add signal_grid: {center_mm, pitch_mm, shape} to the recipe")
    pts = p.grid_points_mm()
    col = (pts[:, 0] - x_mm[0]) / (x_mm[1] - x_mm[0])
    row = (pts[:, 1] - y_mm[0]) / (y_mm[1] - y_mm[0])
    inside = (row >= 0) & (row <= len(y_mm) - 1) & (col >= 0) & (col <= len(x_mm) - 1)
    if inside.sum() < 3:
        raise TeachError(f"only {int(inside.sum())} of the signal grid's {len(pts)} supports "
                         "lie in the camera's field", device="recipes",
                         hint="check signal_grid against pixel_mm and the camera shape")
    return np.column_stack([row[inside], col[inside]])


def _reference_pose(image: np.ndarray, reference: Any, scale: float) -> tuple[Any, float]:
    """The pose of a part's all-channel ``image`` against the taught ``reference``
    (contrast compressed above ``scale``, the reflection threshold)."""
    from pipeline import fusion
    from pipeline.register import Pose

    dy, dx, response = fusion.estimate_shift(np.asarray(reference, np.float32), image,
                                             scale=scale)
    h, w = image.shape
    return Pose((dy, dx), 0.0, ((h - 1) / 2.0, (w - 1) / 2.0)), response


def _register(image: np.ndarray, taught: dict, recipe: Any) -> tuple[Any, str | None]:
    """(pose or None, reason or None) of a part against the taught ``ref_image``."""
    ref = taught.get("ref_image")
    spec = getattr(recipe, "registration", None)
    if ref is None or (spec is not None and not spec.enabled) or \
            np.shape(ref) != image.shape:
        return None, None
    pose, response = _reference_pose(image, ref, FusionParams.of(recipe).reflection_threshold)
    if not response >= MIN_MATCH:
        return pose, (f"misplaced: the part's image does not match the taught part's "
                      f"(correlation {response:.2f}, at least {MIN_MATCH:g}): "
                      "not in the fixture, or another part")
    return pose, None


def _move(a: np.ndarray, pose: Any) -> np.ndarray:
    """A taught (C, H, W) (or (H, W)) array moved to the part by a whole-sample shift."""
    from pipeline import fusion

    if pose is None or pose.is_identity():
        return a
    shift = (round(pose.shift_px[0]), round(pose.shift_px[1]))
    arr = np.asarray(a)
    if arr.ndim == 2:
        return fusion.shift_channels(arr[None], shift, order=0)[0]
    return fusion.shift_channels(arr, shift, order=0)


def _best_move(g: np.ndarray, weights: np.ndarray, usable: np.ndarray, pose: Any,
               ) -> tuple[Any, np.ndarray, np.ndarray]:
    """The whole-sample move of the taught weights that fuses the part best.

    The estimated shift lies between whole samples; of the (up to 4) whole-sample shifts
    round it (floor / ceil per axis, those within ``_AMBIGUOUS_PX`` of it) the one whose
    fused image is darkest where every candidate is usable is taken: a misplaced
    reflection zone lets a reflection into the fused image, a defect is there for every
    candidate alike. Returns the pose at that whole-sample shift (reporting the measured
    shift, ``measured_px``) and the moved weights and usable mask.
    """
    from pipeline import fusion
    from pipeline.register import Pose

    dy, dx = pose.shift_px
    def near(v: float) -> set[int]:  # whole samples within 3/4 of one of the estimate
        return {c for c in (math.floor(v), math.ceil(v)) if abs(c - v) < _AMBIGUOUS_PX}

    cands = sorted({(a, b) for a in near(dy) for b in near(dx)})
    moved = []
    for a, b in cands:
        # the move is whole samples; the pose reported is the shift as measured
        p = Pose((float(a), float(b)), 0.0, pose.centre_px, measured_px=(dy, dx))
        moved.append((p, _move(weights, p), _move(usable, p)))
    if len(moved) == 1:
        return moved[0]
    common = np.logical_and.reduce([m[2] for m in moved])
    if not common.any():
        return min(moved, key=lambda m: (abs(m[0].shift_px[0] - dy) + abs(m[0].shift_px[1] - dx)))
    energy = [float(fusion.fuse(g, w)[common].mean()) for _, w, _ in moved]
    return moved[int(np.argmin(energy))]


class _FusionBase:
    name: ClassVar[str]
    Params: ClassVar[type[FusionParams]] = FusionParams
    devices: ClassVar[tuple[str, ...]] = ("camera", "light")
    needs_teach: ClassVar[bool] = True
    uses_signal: ClassVar[bool] = False

    async def teach(self, ctx: MethodContext, recipe: Any, progress: Progress) -> dict:
        from pipeline import fusion
        from pipeline.register import Pose
        from station.errors import TeachError

        p = FusionParams.of(recipe)
        parts = list(recipe.teach.parts) or (
            [recipe.teach.reference] if recipe.teach.reference else [])
        n = recipe.teach.n_parts or len(parts)
        if n < 1:
            raise TeachError(f"{self.name} learns the noise component from good parts; the "
                             "recipe names none", device="recipes",
                             hint="set teach.parts (simulator) or teach.n_parts")
        total = n + int(self.uses_signal)
        stack: list[np.ndarray] = []
        acq = None
        t0 = time.perf_counter()
        for i in range(n):
            await ctx.present_part(parts[i % len(parts)] if parts else None,
                                   f"good part {i + 1} of {n}")
            acq = await acquire_series(ctx, p)
            series = _normalised(acq, "series")
            if stack:  # the lot's own placement scatter: register to the first part
                pose, _ = _reference_pose(series.sum(axis=0), stack[0].sum(axis=0),
                                          p.reflection_threshold)
                series = _move(series, Pose((-pose.shift_px[0], -pose.shift_px[1])))
            stack.append(series)
            await progress(i + 1, total, f"good part {i + 1} of {n}: {len(stack[-1])} channels")
        est = fusion.learn_noise(np.stack(stack), k=p.outlier_k)
        v = fusion.noise_indicator(est.mean, p.reflection_threshold, guard_px=p.guard_px)
        out: dict[str, np.ndarray] = {"mu": est.mean, "v": v,
                                      "ref_image": est.mean.sum(axis=0).astype(np.float32),
                                      "rejected_fraction": np.asarray(est.rejected_fraction)}
        if self.uses_signal:
            signal = recipe.teach.signal_sample
            await ctx.present_part(signal, "signal sample (artificial defects on the grid)")
            sample = await acquire_series(ctx, p)
            await progress(total, total, "signal sample")
            assert acq is not None
            supports = _supports_px(p, acq.x_mm, acq.y_mm)
            snr = fusion.snr_at_supports(_normalised(sample, "series"), est.mean, supports,
                                         signal_radius_px=p.signal_radius_px,
                                         noise_radius_px=p.noise_radius_px)
            snr_map = fusion.interpolate_supports(snr, supports, est.mean.shape[1:])
            weights = fusion.snr_weights(snr_map, v)
            out.update(snr_supports=snr.astype(np.float32), supports_px=supports)
        else:
            weights = fusion.selective_weights(v)
        out["weights"] = fusion.pack_weights(weights)
        out["usable"] = weights.sum(axis=0) > 0
        out["teach_s"] = np.asarray(time.perf_counter() - t0)
        return out

    async def acquire(self, ctx: MethodContext, recipe: Any) -> Acquisition:
        return await acquire_series(ctx, FusionParams.of(recipe))

    def process(self, acq: Acquisition, taught: dict, recipe: Any) -> Processed:
        from pipeline import fusion

        g = _normalised(acq, "series")
        weights = np.asarray(taught["weights"])
        if weights.shape != g.shape:
            raise ValueError(
                f"the taught weights have shape {weights.shape} (channels, rows, cols), the "
                f"acquisition {g.shape}: the channels or the camera changed since teaching; "
                "prepare the recipe again")
        pose, reason = _register(g.sum(axis=0), taught, recipe)
        usable = np.asarray(taught["usable"], bool)
        if reason is None and pose is not None:
            pose, weights, usable = _best_move(g, weights, usable, pose)
        elif reason is not None:
            usable = np.zeros_like(usable)
        fused = fusion.fuse(g, weights)
        if reason is None and not usable.any():
            reason = "every channel is blind everywhere (no usable pixel)"
        return Processed(score=fused, x_mm=acq.x_mm, y_mm=acq.y_mm, mask=usable, reason=reason,
                         images={"fused": fused, "all_channels": g.sum(axis=0)}, pose=pose)


@register
class FusionNoiseMethod(_FusionBase):
    """Noise-based selective channel fusion (Eq. 6.32-6.34)."""

    name: ClassVar[str] = "fusion-noise"


@register
class FusionSnrMethod(_FusionBase):
    """SNR-based weighted channel fusion (Eq. 6.32-6.39), taught with a signal sample."""

    name: ClassVar[str] = "fusion-snr"
    uses_signal: ClassVar[bool] = True


@register
class DarkfieldMethod(Untaught):
    """Conventional dark field: every source on at once, one frame (the thesis's baseline)."""

    name: ClassVar[str] = "darkfield"
    Params: ClassVar[type[FusionParams]] = FusionParams
    devices: ClassVar[tuple[str, ...]] = ("camera", "light")

    async def acquire(self, ctx: MethodContext, recipe: Any) -> Acquisition:
        p = FusionParams.of(recipe)
        cam, light = await _devices(ctx, p)
        chans = _channels(p, light)
        for ch, pct in zip(chans, p.intensities(len(chans)), strict=True):
            await light.set_intensity(ch, pct)
        t0 = time.perf_counter()
        try:
            await light.enable(chans)
            image = await cam.snap(timeout_s=p.timeout_s)
            await light.all_off()
        except BaseException:
            await light.stop(success=False)
            raise
        t1 = time.perf_counter()
        x, y = p.grid_mm(image.shape)
        meta = {"exposure_us": p.exposure_us, "channels": list(chans),
                "full_scale_dn": _full_scale(cam, p)}
        return Acquisition(data={"image": image}, x_mm=x, y_mm=y, meta=meta,
                           timings_s={"acquisition": t1 - t0, "transfer": 0.0})

    def process(self, acq: Acquisition, taught: dict, recipe: Any) -> Processed:
        image = _normalised(acq, "image")
        # The registration reference: the good parts' mean frame (the taught statistics
        # of a ``sigma`` recipe; the teach parts themselves are taken as they lie).
        ref = taught.get("score_mean")
        pose, reason = _register(image, {"ref_image": ref} if ref is not None else {}, recipe)
        return Processed(score=image, x_mm=acq.x_mm, y_mm=acq.y_mm,
                         mask=np.full(image.shape, reason is None), reason=reason,
                         images={"image": image}, pose=pose)

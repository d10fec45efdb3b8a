"""Telecentric-camera methods: ``inverse-lf`` (thesis ch. 7) and the bright-field baselines
``brightfield`` (area light) and ``collimated`` (collimated light), thesis 7.2.1.

Acquisition goes through the real drivers — a :class:`drivers.camera.Camera` and,
for the inverse light field, :class:`drivers.lfg.LfgClient` — whether they are
hardware or simulators. The pipeline does the maths (:mod:`pipeline.multiplex`
decodes the coded series, :mod:`pipeline.inverse_lf` teaches and inspects).

Recipe ``acquisition`` keys (all optional): ``exposure_us``, ``pixel_format``,
``pixel_mm`` (object-side pixel pitch of the telecentric lens; the image is
centred on the axis), ``timeout_s`` (per frame), ``read_noise_dn`` and
``gain_dn_per_e`` (the camera's EMVA 1288 noise model, used to decide which
coded bits are above the noise), ``code`` ("gray" or "binary"),
``dark_fraction`` (a pixel is a defect when it lost this share of its light),
``global_limit`` (share of the inspectable area that may be dark before the
part as a whole is rejected as misaligned or of the wrong type),
``background_window`` (bright field: median window in pixels; default 15 for
the area light, 7 for collimated light, whose bright region on a lens is small).

The fixture (:mod:`station.fixtures`) is asked to put the method's emitter behind the
part (``ctx.fixture.prepare_camera(emitter)``; the simulator renders it, a line has it
installed).

Design choice: ``inverse-lf`` teaches with pattern/complement pairs of the
Gray-coded series (no global threshold), and its score is the relative loss of
light against the taught reference image, so the common decide step can use a
fixed threshold (``dark_fraction``) that means the same on every part.

Registration (``registration.enabled``, default on): the inverse light field is made for
the reference part where it lay; a lens 0.5 mm off it already loses most of its light
(measured, ``lens-biconvex-bubble``, 0.3 mm camera pixels: CNR 16.8 → 2.5 at 0.5 mm,
100 % false rejects from 1 mm). The image under the taught field cannot tell where the
part went (it goes dark wherever the part is off; a shift beyond the clear band around
the lens leaves no trace of its size), and moving the taught reference image alone does
not bring the light back. So the inspection is a closed loop of two images:

1. the *pose image* with every display pixel on (the generator as an extended source:
   the part shows as it is and moves with it); its shift against the teach's pose image
   (``pose_reference``) by normalised cross-correlation is the part's pose
   (:func:`pipeline.inverse_lf.estimate_part_shift`);
2. the taught field moved by the whole number of microlens pitches nearest that shift
   (the same directions from lenses moved with the part, :func:`~pipeline.inverse_lf.lens_move`;
   display pixels per object mm from the teach's decoded pixels seen through air,
   :func:`~pipeline.inverse_lf.display_px_per_mm`, or ``lfg_px_per_mm`` from the LFG
   calibration); a move of a fraction of a display pixel lights both neighbouring pixels,
   and along an axis the part is off by more than ``SPREAD_PITCH`` of a pitch the
   neighbouring directions too (the rest of the shift, up to half a pitch, turns into a
   direction error through the part's own focusing). The taught reference image and
   inspectable mask move with the part by whole camera pixels.

Every part costs one image more than without registration (one frame and one pattern
upload); the result reports ``pose`` (rotation 0: the correlation measures
translation). A part beyond ``registration.capture_mm`` is NOK "misplaced", as is one whose
pose image does not correlate with the taught one (``MIN_POSE_MATCH``). Measured on the
stability sweep (``docs/benchmarks.md``): 0 % false rejects over 0–4 mm lateral shift.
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
from station.inspection.methods.camera_io import (
    CameraParams,
    coded_series,
    open_camera,
    open_lfg,
    snap,
    snap_acquisition,
)

__all__ = ["BrightfieldMethod", "CameraParams", "CollimatedMethod", "InverseLfMethod",
           "InverseLfParams"]


#: Along an axis on which the part lies more than this share of a microlens pitch off the
#: taught place, the moved field also lights the neighbouring directions (measured on the
#: lens shift sweep: bubble CNR 3.4 / 2.0 / 4.2 / 8.6 at 0.5 / 1 / 2 / 4 mm without,
#: 6.8 / 9.1 / 10.8 / 14.3 with; nominal 16.6).
SPREAD_PITCH = 0.15


#: One entry of the display-pixels-per-object-mm map: finite, within ±10⁴ px/mm.
_PxPerMm = Annotated[float, Field(ge=-1e4, le=1e4, allow_inf_nan=False)]


class InverseLfParams(CameraParams):
    """``inverse-lf``'s keys: the camera's, plus ``lfg_px_per_mm`` (display pixels per
    object mm, ``[du/dx, du/dy, dv/dx, dv/dy]``: the LFG calibration's
    ``world_to_display[:, :2]``), which moves the taught light field with the part; by
    default it is fitted at teach time on the decoded pixels that see the generator through
    air (:func:`pipeline.inverse_lf.display_px_per_mm`)."""

    lfg_px_per_mm: tuple[_PxPerMm, _PxPerMm, _PxPerMm, _PxPerMm] | None = None

    @model_validator(mode="after")
    def _invertible(self) -> InverseLfParams:
        if self.lfg_px_per_mm is not None:
            a, b, c, d = self.lfg_px_per_mm
            if abs(a * d - b * c) < 1e-9:
                raise ValueError("lfg_px_per_mm: the display-pixels-per-mm map must be "
                                 "invertible (its determinant is 0); give the LFG "
                                 "calibration's world_to_display[:, :2]")
        return self


@register
class InverseLfMethod:
    """Inverse light-field illumination: teach on a reference part, inspect with one image."""

    name: ClassVar[str] = "inverse-lf"
    devices: ClassVar[tuple[str, ...]] = ("camera", "lfg")
    needs_teach: ClassVar[bool] = True
    Params: ClassVar[type[CameraParams]] = InverseLfParams

    async def teach(self, ctx: MethodContext, recipe: Any, progress: Progress) -> dict:
        from pipeline import inverse_lf as ilf

        p = InverseLfParams.of(recipe)
        await ctx.present_part(recipe.teach.reference, "reference part")
        cam = await open_camera(ctx, p, "lfg")
        lfg = await open_lfg(ctx)
        v_n, u_n = lfg.info.display
        total = ilf.teach_image_count((v_n, u_n))
        t0 = time.perf_counter()
        try:
            dark, coords, valid, done = await coded_series(cam, lfg, p, progress, total)
            field = ilf.inverse_light_field(coords["u"], coords["v"], valid,
                                            display_shape=(v_n, u_n))
            await lfg.set_pixels(field)
            reference = await snap(cam, p)
            done += 1
            await progress(done, total, "reference image under the inverse light field")
            await lfg.set_pixels(np.ones((v_n, u_n), bool))
            pose_reference = await snap(cam, p)
            done += 1
            await progress(done, total, "pose image (every display pixel on)")
        finally:
            await lfg.clear()
        mask = ilf.inspectable_mask(reference, dark=dark, noise_sigma=p.sigma(reference, dark),
                                    valid=valid)
        out = {"field": field, "reference": reference, "dark": dark, "mask": mask,
               "pose_reference": pose_reference,
               "lens_pitch_px": np.array(float(lfg.info.lens_pitch_px)),
               "teach_images": np.array(done), "teach_s": np.array(time.perf_counter() - t0)}
        if p.lfg_px_per_mm is not None:
            out["lfg_px_per_mm"] = np.array(p.lfg_px_per_mm, np.float64).reshape(2, 2)
        else:
            x, y = p.grid_mm(valid.shape)
            a = ilf.display_px_per_mm(coords["u"], coords["v"], valid, x, y,
                                      lens_pitch_px=float(lfg.info.lens_pitch_px))
            if a is not None:
                out["lfg_px_per_mm"] = a
        return out

    @staticmethod
    def _registers(recipe: Any, taught: dict) -> bool:
        spec = getattr(recipe, "registration", None)
        return (spec is None or spec.enabled) and "pose_reference" in taught

    async def acquire(self, ctx: MethodContext, recipe: Any) -> Acquisition:
        from drivers.errors import DeviceConfigError
        from pipeline import inverse_lf as ilf

        p = InverseLfParams.of(recipe)
        taught = getattr(ctx, "taught", None)
        if not taught or "field" not in taught:
            raise DeviceConfigError(
                "inverse-lf needs the taught light field to show before the snap",
                device="lfg",
                hint="prepare the recipe, and pass its taught data as MethodContext.taught",
            )
        cam = await open_camera(ctx, p, "lfg")
        lfg = await open_lfg(ctx)
        field = np.asarray(taught["field"], bool)
        meta: dict[str, Any] = {"exposure_us": p.exposure_us, "pixel_format": p.pixel_format}
        if not self._registers(recipe, taught):
            return await snap_acquisition(cam, p, meta, show=lfg.set_pixels(field))
        # The closed loop: the pose image, then the taught field moved to the part.
        t0 = time.perf_counter()
        await lfg.set_pixels(np.ones(field.shape, bool))
        pose_image = await snap(cam, p)
        dy, dx, match = ilf.estimate_part_shift(taught["pose_reference"], pose_image,
                                                dark=taught["dark"])
        move, spread = (0.0, 0.0), (0, 0)
        if match >= ilf.MIN_POSE_MATCH and "lfg_px_per_mm" in taught:
            shift = (dx * p.pixel_mm, dy * p.pixel_mm)
            px_per_mm = np.asarray(taught["lfg_px_per_mm"], np.float64).reshape(2, 2)
            pitch_px = float(taught["lens_pitch_px"])
            move, _ = ilf.lens_move(shift, px_per_mm, pitch_px)
            # Off the taught rays by more than a fraction of a pitch: light the
            # neighbouring directions too (ilf.move_field).
            pitch_mm = pitch_px / math.sqrt(abs(float(np.linalg.det(px_per_mm))))
            if math.hypot(*shift) > SPREAD_PITCH * pitch_mm:
                spread = (1, 1)
        acq = await snap_acquisition(
            cam, p, {**meta, "images": 2, "display_move_px": [round(v, 3) for v in move],
                     "display_spread_px": list(spread)},
            show=lfg.set_pixels(ilf.move_field(field, move, spread_px=spread)))
        acq.data["pose_image"] = pose_image
        acq.data["pose_px"] = np.array([dy, dx, match], np.float64)
        acq.timings_s["acquisition"] = time.perf_counter() - t0
        return acq

    def process(self, acq: Acquisition, taught: dict, recipe: Any) -> Processed:
        from pipeline import inverse_lf as ilf
        from pipeline.register import Pose, move_image, move_mask

        p = InverseLfParams.of(recipe)
        image = np.asarray(acq.data["image"], np.float32)
        reference = np.asarray(taught["reference"], np.float32)
        mask = np.asarray(taught["mask"], bool)
        pose, reason = None, None
        found = acq.data.get("pose_px")
        if found is not None and self._registers(recipe, taught):
            dy, dx, match = (float(v) for v in np.asarray(found, np.float64).ravel()[:3])
            h, w = image.shape
            pose = Pose((dy, dx), 0.0, ((h - 1) / 2.0, (w - 1) / 2.0))
            if not match >= ilf.MIN_POSE_MATCH:
                reason = (f"misplaced: the part's pose image does not match the taught part's "
                          f"(correlation {match:.2f}, at least {ilf.MIN_POSE_MATCH:g}): not in "
                          "the fixture, or another part")
            elif not pose.is_identity():
                # The part and the light field moved by it: so do the expectation and the
                # inspectable pixels (nearest camera pixel; the dark frame is the sensor's).
                reference = move_image(reference, pose)
                mask = move_mask(mask, pose)
        res = ilf.inspect_inverse_lf(image, reference, mask, dark=taught["dark"],
                                     dark_fraction=p.dark_fraction,
                                     global_limit=p.global_limit)
        images = {"image": image}
        if "pose_image" in acq.data:
            images["pose_image"] = np.asarray(acq.data["pose_image"], np.float32)
        return Processed(score=res.score, x_mm=acq.x_mm, y_mm=acq.y_mm, mask=mask,
                         reason=reason or res.reason, threshold=float(p.dark_fraction) - 1e-6,
                         images=images, pose=pose, mask_gaps=True)


class _BrightfieldBase(Untaught):
    """One telecentric image under a fixed light; dark spots against the local background."""

    devices: ClassVar[tuple[str, ...]] = ("camera",)
    Params: ClassVar[type[CameraParams]] = CameraParams
    emitter: ClassVar[str] = "area"
    default_window: ClassVar[int] = 15

    async def acquire(self, ctx: MethodContext, recipe: Any) -> Acquisition:
        p = CameraParams.of(recipe)
        cam = await open_camera(ctx, p, self.emitter)
        return await snap_acquisition(cam, p, {"exposure_us": p.exposure_us,
                                                "emitter": self.emitter})

    def process(self, acq: Acquisition, taught: dict, recipe: Any) -> Processed:
        from pipeline import inverse_lf as ilf

        p = CameraParams.of(recipe)
        image = np.asarray(acq.data["image"], np.float32)
        window = p.background_window or self.default_window
        background = ilf.local_background(image, size=window)
        # Judge only where the expected level is well above the noise and the window
        # lies inside a bright region: with collimated light most of a lens is dark
        # (its rays miss the telecentric stop, 7.2.1.1) and the rim of the bright
        # disc would otherwise read as a dark defect. A defect covering up to a
        # quarter of the window is still judged.
        from scipy import ndimage

        bright = (image >= 0.5 * background).astype(np.float32)
        interior = ndimage.uniform_filter(bright, size=window, mode="nearest") >= 0.75
        mask = (background >= 10.0 * p.sigma(background, 0.0)) & interior
        score = ilf.darkness_score(image, background, mask)
        reason = None if mask.any() else "no light reaches the camera"
        return Processed(score=score, x_mm=acq.x_mm, y_mm=acq.y_mm, mask=mask, reason=reason,
                         images={"image": image})


@register
class BrightfieldMethod(_BrightfieldBase):
    name: ClassVar[str] = "brightfield"
    emitter: ClassVar[str] = "area"


@register
class CollimatedMethod(_BrightfieldBase):
    name: ClassVar[str] = "collimated"
    emitter: ClassVar[str] = "collimated"
    default_window: ClassVar[int] = 7


# ---------------------------------------------------------------------------
# Light-field generator calibration (thesis 3.2): a station action, not a method
# ---------------------------------------------------------------------------

#: The empty field the calibration needs (simulator mode): no part, a camera fine
#: enough to resolve the microlenses (several pixels per lens pitch).
CALIBRATION_SCENE: dict[str, Any] = {
    "name": "lfg-calibration-empty-field",
    "object": {"kind": "none"},
    "camera": {"shape": [96, 96], "pixel_mm": 0.1, "acceptance_deg": 1.0,
               "samples_per_pixel": 64},
}

_CAL_KEYS = ("max_rotation_deg", "scene")


async def calibrate_lfg(
    ctx: MethodContext, options: dict[str, Any], progress: Progress
) -> Any:
    """Alg. 3.1 with the telecentric camera and no part, then Fig. 3.4's cell assignment.

    Parameters
    ----------
    ctx : MethodContext
        Needs ``camera`` and ``lfg``.
    options : dict
        :class:`CameraParams` keys (``pixel_mm`` must be the camera's object-side
        pitch) plus ``max_rotation_deg`` (lens-array rotation search, default 5)
        and ``scene`` (simulator mode: the empty-field scene, default
        :data:`CALIBRATION_SCENE`).
    progress : callable
        ``await progress(done, total, text)`` after every image.

    Returns
    -------
    pipeline.lfg_calibration.LfgCalibration
        With ``extra`` holding the image count, the time taken and the field.
    """
    from pipeline import multiplex as mx
    from pipeline.lfg_calibration import assign_central_pixels

    opts = dict(options)
    max_rot = float(opts.pop("max_rotation_deg", 5.0))
    scene = opts.pop("scene", CALIBRATION_SCENE)
    if "pixel_mm" not in opts and scene is CALIBRATION_SCENE:
        opts["pixel_mm"] = CALIBRATION_SCENE["camera"]["pixel_mm"]
    p = CameraParams.from_recipe(opts)
    await ctx.present_part(scene, "empty field (remove every part) for the LFG calibration")
    cam = await open_camera(ctx, p, "lfg")
    lfg = await open_lfg(ctx)
    info = lfg.info
    v_n, u_n = info.display
    total = 1 + 2 * (mx.code_bit_count(u_n) + mx.code_bit_count(v_n))
    t0 = time.perf_counter()
    try:
        _, coords, valid, done = await coded_series(cam, lfg, p, progress, total,
                                                     dark_text="dark frame")
    finally:
        await lfg.clear()
    x, y = p.grid_mm(valid.shape)
    cal = assign_central_pixels(
        coords["u"], coords["v"], valid, x, y, lens_grid=tuple(info.lens_grid),
        lens_pitch_px=float(info.lens_pitch_px), f_ml_mm=float(info.f_ml_mm),
        display_shape=(v_n, u_n), max_rotation_deg=max_rot,
    )
    cal.extra.update(images=done, seconds=round(time.perf_counter() - t0, 3),
                     camera_shape=list(valid.shape), pixel_mm=p.pixel_mm,
                     decoded_fraction=float(valid.mean()))
    return cal

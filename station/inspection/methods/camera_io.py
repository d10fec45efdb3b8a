"""The camera methods' shared acquisition: the camera's parameters, snapping frames on the
camera's grid, showing display patterns on the light-field generator and decoding its coded
series. Used by the camera, schlieren, transport-matrix and dark-field fusion methods.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field

from station.inspection.methods.base import Acquisition, MethodContext, Progress
from station.inspection.params import Exposure, MethodParams, Pitch, Timeout

__all__ = ["CameraParams", "CameraSettings", "coded_series", "open_camera", "open_lfg",
           "pattern_acquisition", "snap", "snap_acquisition"]


class CameraSettings(MethodParams):
    """The camera's acquisition keys, common to every method that snaps with it (the
    dark-field fusion methods' parameters extend them too)."""

    exposure_us: Exposure = 1000.0
    pixel_format: Annotated[str, Field(pattern=r"^[A-Za-z][A-Za-z0-9]{0,31}$")] = "Mono12"
    pixel_mm: Pitch = 0.4
    timeout_s: Timeout = 5.0

    def grid_mm(self, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """Pixel centres (mm) of an image of ``shape``, centred on the optical axis."""
        h, w = shape
        x = -w * self.pixel_mm / 2 + (np.arange(w) + 0.5) * self.pixel_mm
        y = -h * self.pixel_mm / 2 + (np.arange(h) + 0.5) * self.pixel_mm
        return x, y


class CameraParams(CameraSettings):
    """Acquisition keys of the camera methods (``inverse-lf``, ``brightfield``, ``collimated``;
    the LTM and schlieren parameters extend them)."""

    read_noise_dn: Annotated[float, Field(ge=0, le=1e4)] = 4.1
    gain_dn_per_e: Annotated[float, Field(gt=0, le=1e3)] = 0.41
    code: Literal["gray", "binary"] = "gray"
    dark_fraction: Annotated[float, Field(gt=0, lt=1)] = 0.5
    global_limit: Annotated[float, Field(gt=0, le=1)] = 0.15
    background_window: Annotated[int, Field(ge=1, le=255)] | None = None

    def sigma(self, image: np.ndarray, dark: np.ndarray | float) -> np.ndarray:
        """Frame noise (DN) of a frame with mean ``image``: read noise and shot noise."""
        signal = np.maximum(np.asarray(image, np.float32) - dark, 0.0)
        return np.sqrt(self.read_noise_dn**2 + self.gain_dn_per_e * signal).astype(np.float32)


async def open_camera(ctx: MethodContext, p: CameraSettings, emitter: str) -> Any:
    await ctx.fixture.prepare_camera(emitter)
    from drivers.errors import NotConnectedError

    cam = ctx.device("camera")
    try:
        await cam.configure(exposure_us=p.exposure_us, pixel_format=p.pixel_format)
    except NotConnectedError:
        # The camera was not reachable when the station started (a simulated camera
        # has no image before the bench prepared a setup): connect now.
        await cam.connect(timeout_s=p.timeout_s)
        await cam.configure(exposure_us=p.exposure_us, pixel_format=p.pixel_format)
    return cam


async def snap_acquisition(cam, p, meta: dict, show=None) -> Acquisition:
    """Show a pattern (``show``, an awaitable) if given, snap one image, and wrap it with
    the camera's grid; the acquisition time covers showing and snapping."""
    t0 = time.perf_counter()
    if show is not None:
        await show
    image = await snap(cam, p)
    t1 = time.perf_counter()
    x, y = p.grid_mm(image.shape)
    return Acquisition(data={"image": image}, x_mm=x, y_mm=y, meta=meta,
                       timings_s={"acquisition": t1 - t0, "transfer": 0.0})


async def snap(cam: Any, p: CameraParams) -> np.ndarray:
    return (await cam.snap(timeout_s=p.timeout_s)).astype(np.float32)


async def pattern_acquisition(
    cam: Any, lfg: Any, p: CameraParams, masks: Iterable[np.ndarray], meta: dict[str, Any]
) -> Acquisition:
    """A dark frame, then one frame per display mask (the display dark before and after),
    wrapped with the camera's grid; ``meta`` gains ``"images"``, the frames taken (in its
    place where ``meta`` holds the key already).

    ``masks`` is iterated lazily, one (V, U) bool mask shown per frame; the acquisition
    time covers the whole series.
    """
    t0 = time.perf_counter()
    try:
        await lfg.clear()
        dark = await snap(cam, p)
        frames = []
        for mask in masks:
            await lfg.set_pixels(mask)
            frames.append(await snap(cam, p))
    finally:
        await lfg.clear()
    t1 = time.perf_counter()
    images = np.stack(frames)
    x, y = p.grid_mm(images.shape[1:])
    return Acquisition(data={"images": images, "dark": dark}, x_mm=x, y_mm=y,
                       meta={**meta, "images": len(frames) + 1},
                       timings_s={"acquisition": t1 - t0, "transfer": 0.0})


async def coded_series(
    cam: Any, lfg: Any, p: CameraParams, progress: Progress, total: int, *,
    dark_text: str | None = None,
) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray, int]:
    """A dark frame, then show and decode the coded series of both display axes
    (pattern/complement pairs).

    Returns the dark frame, the decoded display coordinates per camera pixel (``"u"``,
    ``"v"``), where both axes decoded above the noise, and the frames taken; ``progress``
    is awaited after every bit (and after the dark frame with ``dark_text``). The caller
    clears the display afterwards.
    """
    from pipeline import multiplex as mx

    await lfg.clear()
    dark = await snap(cam, p)
    done = 1
    if dark_text is not None:
        await progress(done, total, dark_text)
    v_n, u_n = lfg.info.display
    coords: dict[str, np.ndarray] = {}
    valid: np.ndarray | None = None
    for axis, size in (("u", u_n), ("v", v_n)):
        pats: list[np.ndarray] = []
        coms: list[np.ndarray] = []
        for bit in range(mx.code_bit_count(size)):
            for inverted, out in ((False, pats), (True, coms)):
                await lfg.set_pattern(p.code, axis, bit, inverted)
                out.append(await snap(cam, p))
                done += 1
            await progress(done, total, f"coded series {axis} bit {bit}")
        pats_a, coms_a = np.array(pats), np.array(coms)
        noise = p.sigma(np.maximum(pats_a, coms_a), dark).max(axis=0)
        coords[axis], ok = mx.decode_coded_series(pats_a, coms_a, size=size,
                                                  noise_sigma=noise, code=p.code)
        valid = ok if valid is None else valid & ok
    assert valid is not None
    return dark, coords, valid, done


async def open_lfg(ctx: MethodContext) -> Any:
    """The generator (or display) driver, connected, its INFO matching the fixture's setup."""
    from drivers.errors import DeviceConfigError

    lfg = ctx.device("lfg")
    if not lfg.connected:
        await lfg.connect(timeout_s=5.0)
    expected = ctx.fixture.expected_display()
    if expected is not None:
        want = tuple(expected.shape)
        if tuple(lfg.info.display) != want:
            # The display changed with the setup (the simulator serves the emitter's
            # shape): re-read INFO.
            await lfg.connect(timeout_s=5.0)
        if tuple(lfg.info.display) != want:
            raise DeviceConfigError(
                f"the display reports {lfg.info.display[0]}x{lfg.info.display[1]} pixels, the "
                f"{expected.source} has {want[0]}x{want[1]}",
                device="lfg",
                hint="the display must be of the emitter's shape (the simulator bench "
                "serves it)",
            )
    return lfg

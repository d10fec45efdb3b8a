"""Simulated telecentric camera: frames ``T·p`` with sensor noise, behind ``Camera``.

The simulator renders a part once into a sparse light transport matrix ``T``
(camera pixels x emitter pixels, ``sim.render_camera``); the image for any
emitter pattern ``p`` is ``T·p``. :class:`SimCamera` implements the
``drivers.camera.Camera`` protocol on top of that, reading at every snap

- ``transport_provider()`` — the current part's ``T`` (so the bench can swap
  the part under the camera) and the image shape, and
- ``pattern_provider()`` — the current emitter pattern, usually the simulated
  light-field generator's ``.display`` (V, U) in 0..1 flattened row-major, or
  ``None`` for a single-pixel emitter (area / collimated light: ``p = [1]``).

Sensor model (noise is added here, at acquisition, never baked into renders):

    electrons  e ~ Poisson(min(η · t_exp · (T·p), ...)),  clipped at the full well
    e' = e + σ_read · z,  z ~ N(0, 1)
    DN = clip(round(e' · g), 0, 2^bits − 1),  g = (2^bits − 1) / full_well

with ``η = electrons_per_us`` (electrons per µs for unit ``T·p``). ``Mono8``
delivers the top 8 of the ADC's bits, as real cameras do. The mean is
``g·η·t·(T·p)`` and the variance ``g²(signal + σ_read²) + 1/12`` below
saturation. All randomness comes from one ``numpy`` generator seeded at
construction, so a session's frames are reproducible.
"""

from __future__ import annotations

import asyncio
import functools
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.sparse as sp

from drivers.camera.base import CameraInfo
from drivers.errors import (
    ConnectionLostError,
    DeviceConfigError,
    DeviceTimeoutError,
    NotConnectedError,
)

__all__ = ["SimCamera", "SimCameraFaults"]

TransportProvider = Callable[[], Any]  # -> (csr (H*W, P), (H, W)) or an object with both
PatternProvider = Callable[[], np.ndarray]


class SimCameraFaults:
    """Fault injection for :class:`SimCamera`."""

    def __init__(self) -> None:
        self.timeouts = 0
        self.unplugged = False

    def timeout_next(self, n: int = 1) -> None:
        """The next ``n`` snaps deliver no frame (the trigger is lost)."""
        self.timeouts += n

    def disconnect(self) -> None:
        """Unplug the camera: snaps fail with ConnectionLostError until ``connect()``."""
        self.unplugged = True

    def clear(self) -> None:
        self.timeouts = 0
        self.unplugged = False


class SimCamera:
    """A monochrome telecentric camera looking at the simulated bench.

    Parameters
    ----------
    transport_provider : callable
        ``() -> (T, (H, W))`` with ``T`` a scipy.sparse matrix (H*W, P), or
        ``() -> render`` with ``.transport`` and ``.image_shape`` (a ``CameraRender``).
    pattern_provider : callable, optional
        ``() -> p``, float (P,) or any shape with P elements (e.g. an LFG display
        (V, U)), values 0..1; None means ``p = 1`` (single-pixel emitters).
    seed : int
        Seed of the shot and read noise.
    bit_depth : int
        ADC bits (8..16); Mono12 on the JAI GO-5000M of thesis App. A.3.
    full_well : float
        Electrons at saturation (``.full_well_e``).
    read_noise : float
        Read noise, electrons rms (``.read_noise_e``).
    electrons_per_us : float
        Electrons per µs of exposure for unit ``T·p``.
    exposure_range_us : (float, float)
        Exposures the camera accepts.
    name, model : str
        Device name and model string.
    """

    def __init__(
        self,
        transport_provider: TransportProvider,
        pattern_provider: PatternProvider | None = None,
        *,
        seed: int = 0,
        bit_depth: int = 12,
        full_well: float = 10000.0,
        read_noise: float = 10.0,
        electrons_per_us: float = 1.0,
        exposure_range_us: tuple[float, float] = (10.0, 1e7),
        name: str = "camera",
        model: str = "lfinspect simulated telecentric camera",
    ) -> None:
        if not 8 <= bit_depth <= 16:
            raise ValueError(f"bit_depth must be 8..16, got {bit_depth}")
        if full_well <= 0 or read_noise < 0 or electrons_per_us <= 0:
            raise ValueError(
                "full_well and electrons_per_us must be > 0 and read_noise >= 0, got "
                f"{full_well}, {electrons_per_us}, {read_noise}"
            )
        self.transport_provider = transport_provider
        self.pattern_provider = pattern_provider
        self.bit_depth = int(bit_depth)
        self.full_well_e = float(full_well)
        self.read_noise_e = float(read_noise)
        self.electrons_per_us = float(electrons_per_us)
        self.exposure_range_us = (float(exposure_range_us[0]), float(exposure_range_us[1]))
        self.name = name
        self.model = model
        self.pixel_formats = ("Mono8", "Mono12") if bit_depth >= 12 else ("Mono8",)
        self.faults = SimCameraFaults()
        self.frames = 0
        self.exposure_us: float | None = None
        self.pixel_format = "Mono12" if bit_depth >= 12 else "Mono8"
        self._rng = np.random.default_rng(seed)
        self._connected = False
        self._shape: tuple[int, int] | None = None  # image shape read at connect
        self._lock = asyncio.Lock()

    @property
    def gain_dn_per_e(self) -> float:
        """ADC gain ``g`` at the native bit depth (full well -> full scale)."""
        return (2**self.bit_depth - 1) / self.full_well_e

    # -- Camera protocol -----------------------------------------------------------

    async def connect(self, timeout_s: float = 10.0) -> CameraInfo:
        _, shape = self._transport()
        self.faults.unplugged = False
        self._connected = True
        self._shape = (int(shape[0]), int(shape[1]))
        return self._make_info(self._shape)

    @property
    def info(self) -> CameraInfo | None:
        """What the camera offers (as at the last ``connect``); ``None`` while not connected."""
        if not self.connected or self._shape is None:
            return None
        return self._make_info(self._shape)

    @property
    def connected(self) -> bool:
        return self._connected and not self.faults.unplugged

    def _make_info(self, shape: tuple[int, int]) -> CameraInfo:
        return CameraInfo(
            width=int(shape[1]),
            height=int(shape[0]),
            bit_depth=8 if self.pixel_format == "Mono8" else self.bit_depth,
            pixel_formats=self.pixel_formats,
            model=self.model,
            serial="SIM-0",
            trigger="software",
        )

    async def configure(self, *, exposure_us: float, pixel_format: str = "Mono12") -> None:
        self._check()
        lo, hi = self.exposure_range_us
        if not lo <= float(exposure_us) <= hi:
            raise DeviceConfigError(
                f"exposure {exposure_us} us outside the camera's {lo}..{hi} us",
                device=self.name,
                hint="choose an exposure in range",
            )
        if pixel_format not in self.pixel_formats:
            raise DeviceConfigError(
                f"pixel format {pixel_format!r} not available; this camera offers "
                f"{list(self.pixel_formats)}",
                device=self.name,
                hint="choose one of the offered formats",
            )
        self.exposure_us = float(exposure_us)
        self.pixel_format = pixel_format

    async def snap(self, *, timeout_s: float) -> np.ndarray:
        """One frame, uint16 (H, W), ``0 .. 2**bits - 1`` of the pixel format."""
        self._check()
        if self.exposure_us is None:
            raise NotConnectedError(
                "camera not configured", device=self.name, hint="call configure() first"
            )
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        async with self._lock:
            if self.faults.timeouts:
                self.faults.timeouts -= 1
                await asyncio.sleep(timeout_s)
                raise DeviceTimeoutError(
                    f"no frame within {timeout_s} s (software trigger lost)",
                    device=self.name,
                    hint="check the trigger; retry the snap",
                )
            # Read the pattern now: the frame shows what the emitter shows at the trigger.
            T, shape = self._transport()
            p = self._pattern(T.shape[1])
            loop = asyncio.get_running_loop()
            work = functools.partial(self._expose, T, shape, p, self.exposure_us)
            try:
                async with asyncio.timeout(timeout_s):
                    frame = await loop.run_in_executor(None, work)
            except TimeoutError as exc:
                raise DeviceTimeoutError(
                    f"no frame within {timeout_s} s (rendering the frame took longer)",
                    device=self.name,
                    hint="allow a longer timeout for large simulated images",
                ) from exc
            self.frames += 1
            return frame

    async def stop(self, success: bool = True) -> None:
        """Nothing to make safe on a camera; never raises."""

    async def close(self) -> None:
        self._connected = False

    # -- model -----------------------------------------------------------------------

    def expected_electrons(self, exposure_us: float | None = None) -> np.ndarray:
        """Noise-free mean signal, electrons float64 (H, W), before the full-well clip."""
        T, shape = self._transport()
        p = self._pattern(T.shape[1])
        t = self.exposure_us if exposure_us is None else float(exposure_us)
        if t is None:
            raise ValueError("no exposure: configure() first or pass exposure_us")
        signal = np.asarray(T @ p, dtype=np.float64).reshape(shape)
        return self.electrons_per_us * t * signal

    def _expose(
        self, T: sp.spmatrix, shape: tuple[int, int], p: np.ndarray, exposure_us: float
    ) -> np.ndarray:
        signal = np.asarray(T @ p, dtype=np.float64).reshape(shape)
        mean_e = np.clip(self.electrons_per_us * exposure_us * signal, 0.0, None)
        # Poisson beyond the well is pointless and, for huge means, slow: cap the mean.
        electrons = self._rng.poisson(np.minimum(mean_e, 4.0 * self.full_well_e))
        # float32 from here: 24 bits hold any electron count below 1.6e7 exactly.
        e = np.minimum(electrons, self.full_well_e).astype(np.float32)
        if self.read_noise_e > 0:
            read = self._rng.standard_normal(size=shape, dtype=np.float32)
            read *= np.float32(self.read_noise_e)
            e += read
        e *= np.float32(self.gain_dn_per_e)
        np.rint(e, out=e)
        np.clip(e, 0, 2**self.bit_depth - 1, out=e)
        dn = e.astype(np.uint16)
        if self.pixel_format == "Mono8":
            dn >>= np.uint16(self.bit_depth - 8)
        return dn

    # -- plumbing ----------------------------------------------------------------------

    def _check(self) -> None:
        if self.faults.unplugged:
            raise ConnectionLostError(
                "camera disconnected", device=self.name, hint="reconnect with connect()"
            )
        if not self._connected:
            raise NotConnectedError(
                "camera not connected", device=self.name, hint="call connect() first"
            )

    def _transport(self) -> tuple[sp.spmatrix, tuple[int, int]]:
        got = self.transport_provider()
        if hasattr(got, "transport") and hasattr(got, "image_shape"):
            T, shape = got.transport, got.image_shape
        else:
            T, shape = got
        shape = (int(shape[0]), int(shape[1]))
        if not sp.issparse(T) or T.ndim != 2 or T.shape[0] != shape[0] * shape[1]:
            raise ValueError(
                f"transport must be a sparse (H*W, P) matrix for image shape {shape}, "
                f"got {type(T).__name__} {getattr(T, 'shape', None)}"
            )
        return T, shape

    def _pattern(self, n: int) -> np.ndarray:
        if self.pattern_provider is None:
            if n != 1:
                raise DeviceConfigError(
                    f"the transport has {n} emitter pixels but the camera has no pattern source",
                    device=self.name,
                    hint="give SimCamera a pattern_provider (e.g. the LFG simulator's display)",
                )
            return np.ones(1, dtype=np.float32)
        p = np.asarray(self.pattern_provider(), dtype=np.float32).reshape(-1)
        if p.size != n:
            raise DeviceConfigError(
                f"emitter pattern has {p.size} pixels, the transport expects {n}",
                device=self.name,
                hint="the LFG display (V, U) must match the render's emitter_shape",
            )
        return p

"""GenICam camera on harvesters: one software-triggered frame per ``snap``.

Thesis App. A.3 uses a JAI GO-5000M-PGE (GigE Vision, 2560 x 2048, Mono8 /
Mono10 / Mono12 and packed variants) behind a telecentric lens. Any GenTL
producer works: the vendor's ``.cti`` for the real camera, ``viky.cti`` from
the ``genicam`` wheel for tests.

Design choices (STYLE.md, genicam/harvesters):

- harvesters is blocking and not thread-safe: every call runs in a worker
  thread (``run_in_executor``) under one asyncio lock, so calls never overlap
  and the event loop never blocks.
- Software trigger where the node map has ``TriggerMode``/``TriggerSource``/
  ``TriggerSoftware`` (SFNC): acquisition stays armed and each snap drains
  stale buffers, fires ``TriggerSoftware`` and fetches one frame. A producer
  without them (Viky) runs "free-run": each snap starts acquisition, takes the
  first frame and stops, so no frame exposed before the call is returned.
  Absent features are logged once and listed in ``CameraInfo.missing_features``.
- Every fetch has an explicit timeout; the frame is decoded by
  ``drivers.camera.codec`` into a new array *before* the buffer goes back to
  the producer (the ``with`` block).
- harvesters has no reliable recovery, so after a fetch fault the acquirer is
  destroyed and rebuilt with the stored configuration; ``close`` resets the
  harvester (unloads the producer).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from drivers.errors import (
    AcquisitionError,
    ConnectionLostError,
    DeviceConfigError,
    DeviceError,
    DeviceTimeoutError,
    NotConnectedError,
)

from . import codec
from .base import CameraInfo

__all__ = ["GenICamCamera", "default_cti_files"]

log = logging.getLogger(__name__)

TRIGGER_FEATURES = ("TriggerSelector", "TriggerMode", "TriggerSource", "TriggerSoftware")
EXPOSURE_FEATURES = ("ExposureTime", "ExposureTimeAbs")  # SFNC, then pre-SFNC 2.0 GigE name


def default_cti_files() -> list[str]:
    """GenTL producers named by ``GENICAM_GENTL64_PATH`` (the GenTL standard's variable)."""
    out: list[str] = []
    for d in os.environ.get("GENICAM_GENTL64_PATH", "").split(os.pathsep):
        if d and Path(d).is_dir():
            out.extend(sorted(str(p) for p in Path(d).glob("*.cti")))
    return out


def _harvester() -> Any:
    from harvesters.core import Harvester

    return Harvester()


def _genicam_errors() -> tuple[type[BaseException], ...]:
    from genicam.genapi import GenericException as GenApiError
    from genicam.gentl import GenericException as GenTLError

    return (GenTLError, GenApiError)


def _timeout_error() -> type[BaseException]:
    from genicam.gentl import TimeoutException

    return TimeoutException


class GenICamCamera:
    """A monochrome GenICam camera (implements ``drivers.camera.Camera``).

    Parameters
    ----------
    cti : path or sequence of paths, optional
        GenTL producer file(s); default: every ``.cti`` in ``GENICAM_GENTL64_PATH``.
    device : int or dict
        Which camera: an index into the producer's device list, or properties
        to match, e.g. ``{"serial_number": "U500123"}`` or ``{"model": "GO-5000M-PGE"}``.
    serial : str, optional
        Shorthand for ``device={"serial_number": serial}``; wins over ``device``.
    name : str
        Device name in errors and logs.
    num_buffers : int
        Buffers announced to the producer.
    harvester_factory : callable, optional
        Makes the ``harvesters.core.Harvester``; tests pass a fake.
    """

    def __init__(
        self,
        cti: str | os.PathLike | Sequence[str | os.PathLike] | None = None,
        *,
        device: int | dict[str, str] = 0,
        serial: str | None = None,
        name: str = "camera",
        num_buffers: int = 3,
        harvester_factory: Callable[[], Any] = _harvester,
    ) -> None:
        if cti is None:
            files = default_cti_files()
        elif isinstance(cti, str | os.PathLike):
            files = [os.fspath(cti)]
        else:
            files = [os.fspath(c) for c in cti]
        self.cti_files = files
        self.device: int | dict[str, str] = {"serial_number": serial} if serial else device
        self.name = name
        self.num_buffers = int(num_buffers)
        self._factory = harvester_factory
        self._h: Any = None
        self._ia: Any = None
        self._lock = asyncio.Lock()
        self._info: CameraInfo | None = None
        self._config: dict[str, Any] | None = None
        self._features: dict[str, Any] = {}  # set_feature values, re-applied after a rebuild
        self._trigger = "free-run"
        self._missing: tuple[str, ...] = ()
        self.exposure_us: float | None = None
        self.pixel_format: str | None = None
        self.rebuilds = 0

    # -- helpers -------------------------------------------------------------

    async def _call(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        async with self._lock:
            loop = asyncio.get_running_loop()
            return await loop.run_in_executor(None, functools.partial(fn, *args, **kwargs))

    def _err(self, cls: type[DeviceError], message: str, hint: str) -> DeviceError:
        return cls(message, device=self.name, hint=hint)

    @property
    def info(self) -> CameraInfo | None:
        """What the camera offers, read at ``connect``; ``None`` while not connected."""
        return self._info

    @property
    def connected(self) -> bool:
        return self._info is not None

    def _need_info(self) -> CameraInfo:
        if self._info is None:
            raise self._err(NotConnectedError, "camera not connected", "call connect() first")
        return self._info

    @property
    def missing_features(self) -> tuple[str, ...]:
        return self._missing

    # -- lifecycle -------------------------------------------------------------

    async def connect(self, timeout_s: float = 10.0) -> CameraInfo:
        """Load the producer, open the camera, read what it offers (forgets old settings)."""
        await self.close()
        self._config = None
        self._features = {}
        if not self.cti_files:
            raise self._err(
                NotConnectedError,
                "no GenTL producer (.cti) given",
                "pass cti=... or set GENICAM_GENTL64_PATH to the vendor's producer folder",
            )
        try:
            async with asyncio.timeout(timeout_s):
                info = await self._call(self._connect_blocking)
        except TimeoutError as exc:
            # The worker may still finish; close() then releases what it opened.
            raise self._err(
                DeviceTimeoutError,
                f"camera did not open within {timeout_s} s",
                "check the network link and that no other program owns the camera",
            ) from exc
        except DeviceError:
            await self.close()
            raise
        self._info = info
        if self._missing:
            log.warning(
                "%s: the node map lacks %s; %s",
                self.name,
                ", ".join(self._missing),
                "snaps run free (start, first frame, stop)"
                if self._trigger == "free-run"
                else "those settings are skipped",
            )
        return info

    def _connect_blocking(self) -> CameraInfo:
        for f in self.cti_files:
            if not Path(f).is_file():
                raise self._err(
                    NotConnectedError,
                    f"GenTL producer {f} does not exist",
                    "install the camera vendor's GenTL producer or fix the path",
                )
        h = self._factory()
        self._h = h
        for f in self.cti_files:
            h.add_file(f)
        h.update()
        devices = list(h.device_info_list)
        if not devices:
            raise self._err(
                NotConnectedError,
                f"no camera found by {', '.join(self.cti_files)}",
                "check power, cable and IP configuration (GigE: same subnet, jumbo frames)",
            )
        self._open_acquirer()
        nm = self._ia.remote_device.node_map
        missing = [n for n in (*TRIGGER_FEATURES, "ExposureTime") if not nm.has_node(n)]
        if "ExposureTime" in missing and nm.has_node("ExposureTimeAbs"):
            missing.remove("ExposureTime")
        self._missing = tuple(missing)
        self._trigger = (
            "software"
            if all(nm.has_node(n) for n in ("TriggerMode", "TriggerSource", "TriggerSoftware"))
            and "Software" in _symbolics(nm, "TriggerSource")
            else "free-run"
        )
        self.pixel_format = str(nm.PixelFormat.value)
        return self._read_info()

    def _read_info(self) -> CameraInfo:
        nm = self._ia.remote_device.node_map
        offered = [f for f in _symbolics(nm, "PixelFormat") if f in codec.PIXEL_FORMATS]
        dev_info = self._device_info()
        model = _node_value(nm, "DeviceModelName") or getattr(dev_info, "model", "") or ""
        vendor = _node_value(nm, "DeviceVendorName") or getattr(dev_info, "vendor", "") or ""
        serial = _node_value(nm, "DeviceSerialNumber") or getattr(dev_info, "serial_number", "")
        fmt = codec.PIXEL_FORMATS.get(str(nm.PixelFormat.value))
        return CameraInfo(
            width=int(nm.Width.value),
            height=int(nm.Height.value),
            bit_depth=fmt.bits if fmt else 0,
            pixel_formats=tuple(offered),
            model=f"{vendor} {model}".strip(),
            serial=str(serial or ""),
            trigger=self._trigger,
            missing_features=self._missing,
        )

    def _device_info(self) -> Any:
        devices = list(self._h.device_info_list)
        if isinstance(self.device, int):
            return devices[self.device] if 0 <= self.device < len(devices) else None
        return next(
            (d for d in devices if all(getattr(d, k, None) == v for k, v in self.device.items())),
            None,
        )

    def _open_acquirer(self) -> None:
        try:
            ia = self._h.create(self.device)
        except (ValueError, IndexError) as exc:
            raise self._err(
                NotConnectedError,
                f"camera {self.device!r} not among {len(self._h.device_info_list)} found: {exc}",
                "use an index into the device list or matching properties (serial_number, model)",
            ) from exc
        except _genicam_errors() as exc:
            raise self._err(
                NotConnectedError,
                f"cannot open camera {self.device!r}: {exc}",
                "another program may own it; close that program or power-cycle the camera",
            ) from exc
        ia.num_buffers = max(ia.min_num_buffers, self.num_buffers)
        self._ia = ia

    def _destroy_acquirer(self) -> None:
        ia, self._ia = self._ia, None
        if ia is None:
            return
        with contextlib.suppress(Exception):
            ia.stop()
        with contextlib.suppress(Exception):
            ia.destroy()

    def _rebuild(self) -> None:
        """Destroy the acquirer and open it again with the stored configuration."""
        self._destroy_acquirer()
        self.rebuilds += 1
        try:
            self._open_acquirer()
            if self._config is not None:
                self._configure_blocking(**self._config)
            for feature, value in self._features.items():
                self._set_feature_blocking(feature, value)
        except DeviceError:
            self._destroy_acquirer()
            raise
        except Exception as exc:
            self._destroy_acquirer()
            raise self._err(
                ConnectionLostError,
                f"could not reopen the camera after a fault: {exc}",
                "check power and cable, then connect() again",
            ) from exc

    async def stop(self, success: bool = True) -> None:
        """Abort acquisition (the camera holds no hazard); never raises."""
        if self._ia is None:
            return
        try:
            await self._call(self._ia.stop)
        except Exception as exc:
            log.warning("%s: stop failed: %s", self.name, exc)

    async def close(self) -> None:
        """Destroy the acquirer and reset the harvester. Idempotent."""
        if self._h is None and self._ia is None:
            return
        await self._call(self._close_blocking)
        self._info = None

    def _close_blocking(self) -> None:
        self._destroy_acquirer()
        h, self._h = self._h, None
        if h is not None:
            with contextlib.suppress(Exception):
                h.reset()

    # -- configuration --------------------------------------------------------

    async def configure(self, *, exposure_us: float, pixel_format: str = "Mono12") -> None:
        """Set pixel format, exposure and software triggering (where the camera has them)."""
        self._need_info()  # raises NotConnectedError first
        if not exposure_us > 0:
            raise ValueError(f"exposure_us must be > 0, got {exposure_us}")
        cfg = {"exposure_us": float(exposure_us), "pixel_format": str(pixel_format)}
        await self._call(self._ensure_acquirer)
        await self._call(self._configure_blocking, **cfg)
        self._config = cfg
        self._info = await self._call(self._read_info)

    def _ensure_acquirer(self) -> None:
        if self._ia is None:
            self._rebuild()

    def _configure_blocking(self, *, exposure_us: float, pixel_format: str) -> None:
        ia = self._ia
        nm = ia.remote_device.node_map
        # Most nodes are locked while streaming (TLParamsLocked).
        ia.stop()
        offered = _symbolics(nm, "PixelFormat")
        if pixel_format not in offered or pixel_format not in codec.PIXEL_FORMATS:
            usable = [f for f in offered if f in codec.PIXEL_FORMATS]
            raise self._err(
                DeviceConfigError,
                f"pixel format {pixel_format!r} not available; this camera offers {usable}",
                "choose one of the offered monochrome formats",
            )
        try:
            nm.PixelFormat.value = pixel_format
            self.pixel_format = pixel_format
            self._set_exposure(nm, exposure_us)
            self._set_trigger(nm)
            if nm.has_node("AcquisitionMode") and "Continuous" in _symbolics(nm, "AcquisitionMode"):
                _set(nm, "AcquisitionMode", "Continuous")
        except _genicam_errors() as exc:
            raise self._err(
                DeviceConfigError,
                f"the camera refused the configuration: {exc}",
                "check the value against the camera's limits",
            ) from exc
        if self._trigger == "software":
            ia.start()

    def _set_exposure(self, nm: Any, exposure_us: float) -> None:
        node_name = next((n for n in EXPOSURE_FEATURES if nm.has_node(n)), None)
        if node_name is None:
            self.exposure_us = None
            log.info(
                "%s: no ExposureTime node; exposure %.0f us not applied", self.name, exposure_us
            )
            return
        if nm.has_node("ExposureAuto"):
            _set(nm, "ExposureAuto", "Off")
        node = nm.get_node(node_name)
        lo, hi = float(node.min), float(node.max)
        if not lo <= exposure_us <= hi:
            raise self._err(
                DeviceConfigError,
                f"exposure {exposure_us} us outside the camera's {lo}..{hi} us",
                "choose an exposure in range",
            )
        node.value = float(exposure_us)
        self.exposure_us = float(node.value)

    def _set_trigger(self, nm: Any) -> None:
        if nm.has_node("TriggerSelector"):
            selectors = _symbolics(nm, "TriggerSelector")
            for sel in ("FrameStart", "AcquisitionStart"):
                if sel in selectors:
                    _set(nm, "TriggerSelector", sel)
                    break
        if self._trigger == "software":
            _set(nm, "TriggerMode", "On")
            _set(nm, "TriggerSource", "Software")
        elif nm.has_node("TriggerMode"):
            _set(nm, "TriggerMode", "Off")

    async def set_feature(self, feature: str, value: Any) -> None:
        """Set any node (vendor features, frame rate, region); DeviceConfigError if refused."""
        await self._call(self._ensure_acquirer)
        await self._call(self._set_feature_blocking, feature, value)
        self._features[feature] = value
        self._info = await self._call(self._read_info)

    def _set_feature_blocking(self, feature: str, value: Any) -> None:
        nm = self._ia.remote_device.node_map
        if not nm.has_node(feature):
            raise self._err(
                DeviceConfigError,
                f"the camera has no feature {feature!r}",
                "check the name in the camera's GenICam documentation",
            )
        was = self._ia.is_acquiring()
        self._ia.stop()
        try:
            nm.get_node(feature).value = value
        except _genicam_errors() as exc:
            raise self._err(
                DeviceConfigError, f"{feature} = {value!r} refused: {exc}", "check the limits"
            ) from exc
        finally:
            if was:
                self._ia.start()

    async def get_feature(self, feature: str) -> Any:
        """Read any node's value."""
        await self._call(self._ensure_acquirer)
        return await self._call(lambda: self._ia.remote_device.node_map.get_node(feature).value)

    # -- acquisition -------------------------------------------------------------

    async def snap(self, *, timeout_s: float) -> np.ndarray:
        """One frame as uint16 (height, width); software-triggered where possible."""
        self._need_info()
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        if self._config is None:
            raise self._err(
                NotConnectedError, "camera not configured", "call configure(exposure_us=...) first"
            )
        return await self._call(self._snap_blocking, float(timeout_s))

    def _snap_blocking(self, timeout_s: float) -> np.ndarray:
        if self._ia is None:
            self._rebuild()
        ia = self._ia
        timeout_exc = _timeout_error()
        try:
            if self._trigger == "software":
                if not ia.is_acquiring():
                    ia.start()
                self._drain(ia)
                ia.remote_device.node_map.get_node("TriggerSoftware").execute()
                return self._fetch(ia, timeout_s)
            ia.start()
            try:
                return self._fetch(ia, timeout_s)
            finally:
                ia.stop()
        except timeout_exc as exc:
            self._rebuild()
            raise self._err(
                DeviceTimeoutError,
                f"no frame within {timeout_s} s ({self._trigger} mode)",
                "make the timeout longer than exposure plus readout; the acquirer was rebuilt",
            ) from exc
        except _genicam_errors() as exc:
            self._destroy_acquirer()  # rebuilt on the next call
            raise self._err(
                AcquisitionError,
                f"acquisition failed: {exc}",
                "the acquirer was destroyed and is rebuilt on the next snap; "
                "check cable and bandwidth if this repeats",
            ) from exc

    @staticmethod
    def _drain(ia: Any) -> None:
        """Give back frames that arrived before the trigger (stale)."""
        for _ in range(64):
            buf = ia.try_fetch(timeout=1e-3)
            if buf is None:
                return
            buf.queue()

    def _fetch(self, ia: Any, timeout_s: float) -> np.ndarray:
        with ia.fetch(timeout=timeout_s) as buf:
            comp = buf.payload.components[0]
            fmt = str(comp.data_format)
            width, height = int(comp.width), int(comp.height)
            pad = int(getattr(comp, "x_padding", 0) or 0)
            pitch = codec.frame_bytes(fmt, width) + pad if pad else None
            # decode_frame copies: nothing refers to the buffer once it is re-queued.
            return codec.decode_frame(
                buf.module.raw_buffer,
                fmt,
                width,
                height,
                offset=int(comp.data_offset),
                line_pitch=pitch,
            )


def _symbolics(nm: Any, feature: str) -> tuple[str, ...]:
    if not nm.has_node(feature):
        return ()
    node = nm.get_node(feature)
    try:
        return tuple(str(s) for s in node.symbolics)
    except Exception:
        return ()


def _node_value(nm: Any, feature: str) -> Any:
    if not nm.has_node(feature):
        return None
    try:
        return nm.get_node(feature).value
    except Exception:
        return None


def _set(nm: Any, feature: str, value: Any) -> None:
    """Write a node unless it already holds the value (locked nodes refuse even no-op writes)."""
    node = nm.get_node(feature)
    if _node_value(nm, feature) != value:
        node.value = value

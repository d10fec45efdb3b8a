"""The camera interface the station and the camera methods program against.

``GenICamCamera`` (harvesters, real GigE Vision / USB3 Vision cameras such as
the JAI GO-5000M-PGE of thesis App. A.3) and ``sim.devices.camera.SimCamera``
(frames ``T·p`` from a render) both implement :class:`Camera`, so a method
runs unchanged on the bench and on the simulator. Kept as a structural
``Protocol`` so neither implementation inherits from the other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from drivers.base import Device

__all__ = ["Camera", "CameraInfo"]


@dataclass(frozen=True)
class CameraInfo:
    """What a connected camera offers.

    Attributes
    ----------
    width, height : int
        Image size in pixels of the current region (``snap`` returns (height, width)).
    bit_depth : int
        Significant bits per pixel of the current pixel format (8, 10, 12, ...).
    pixel_formats : tuple of str
        Pixel formats the camera offers and this driver can decode (PFNC names).
    model : str
        Vendor and model.
    serial : str
        Serial number, "" if the camera does not report one.
    trigger : str
        ``"software"`` (each snap fires a software trigger) or ``"free-run"``
        (the camera has no software trigger; each snap starts acquisition,
        takes the first frame and stops).
    missing_features : tuple of str
        Standard features (SFNC node names) the camera lacks, e.g. ``ExposureTime``.
    """

    width: int
    height: int
    bit_depth: int
    pixel_formats: tuple[str, ...]
    model: str
    serial: str = ""
    trigger: str = "software"
    missing_features: tuple[str, ...] = ()


@runtime_checkable
class Camera(Device, Protocol):
    """One monochrome area camera, one software-triggered frame per ``snap``.

    A :class:`drivers.base.Device` (``info`` is the :class:`CameraInfo` of the last
    ``connect``, ``None`` while not connected). All methods are coroutines; blocking
    work runs in a thread. ``stop(success=False)`` aborts any acquisition and never raises.
    """

    name: str

    @property
    def info(self) -> CameraInfo | None: ...

    async def connect(self, timeout_s: float = 10.0) -> CameraInfo: ...

    async def configure(self, *, exposure_us: float, pixel_format: str = "Mono12") -> None: ...

    async def snap(self, *, timeout_s: float) -> np.ndarray:
        """One frame, uint16 (height, width), values ``0 .. 2**bit_depth - 1``."""
        ...

    async def stop(self, success: bool = True) -> None: ...

    async def close(self) -> None: ...

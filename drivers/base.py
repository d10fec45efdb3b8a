"""The one contract every device driver keeps, and the set of devices a station runs.

Every driver — the laser scanner, the PSD, the light-field generator, a GenICam
camera, the light controller, and every simulator stand-in — is a :class:`Device`:

* ``name`` — the device's name in errors, logs and conditions (``"scanner"``, ...);
* ``info`` — what the device reported at its last ``connect`` (a frozen dataclass of
  the driver's own ``...Info`` type), or ``None`` while it is not connected. Reading it
  **never raises**, so a status page can always list a device;
* ``connected`` — True while the link is up and ``info`` is known;
* ``await connect(timeout_s=...)`` — open (or re-open after a fault) the link, read the
  identity, leave the device safe; returns ``info``; raises a
  :class:`~drivers.errors.DeviceError` naming the device and what to do;
* ``await stop(success=True)`` — end what the device is doing. ``success=False`` means
  "make yourself safe" (laser off, display dark, light off) and **never raises**;
* ``await close()`` — make safe where possible and release the link. Idempotent.

A device's own fault (an ERROR frame, a Modbus exception) is one
:class:`~drivers.errors.DeviceFaultError` carrying the device's number in
``device_code``.

:class:`DeviceSet` is the devices of one station by kind. ``connect_all`` connects
them concurrently and collects every failure by name into one
:class:`DevicesNotConnectedError` (after ophyd-async's ``wait_for_connection``), so a
station with two faulty devices says so once, naming both; ``make_safe_all`` and
``close_all`` never raise. The daemon, ``station inspect`` and the evaluation all go
through it.

Design choice: a structural :class:`~typing.Protocol`, not a base class: the drivers
share no code, only the contract, and the simulators implement it without inheriting
from the hardware drivers.
"""

from __future__ import annotations

import abc
import asyncio
import logging
from collections.abc import Iterable, Mapping
from typing import Any, Protocol, Self, runtime_checkable

from drivers.errors import DeviceError, DeviceFaultError, NotConnectedError

__all__ = [
    "ConnectOnEnter",
    "Device",
    "DeviceFaultError",
    "DeviceSet",
    "DevicesNotConnectedError",
]

_log = logging.getLogger(__name__)


@runtime_checkable
class Device(Protocol):
    """One device behind one link (see the module docstring for the contract)."""

    name: str

    @property
    def info(self) -> Any | None:
        """The identity read at the last ``connect``; ``None`` while not connected."""
        ...

    @property
    def connected(self) -> bool: ...

    async def connect(self, timeout_s: float = ...) -> Any: ...

    async def stop(self, success: bool = True) -> None: ...

    async def close(self) -> None: ...


class ConnectOnEnter(abc.ABC):
    """``async with device:`` connects on entry (default timeout) and closes on exit."""

    @abc.abstractmethod
    async def connect(self) -> Any:
        """Open the link (see :class:`Device`)."""

    @abc.abstractmethod
    async def close(self) -> None:
        """Release the link (see :class:`Device`)."""

    async def __aenter__(self) -> Self:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


class DevicesNotConnectedError(NotConnectedError):
    """One or more devices of a :class:`DeviceSet` failed to connect.

    Attributes
    ----------
    errors : dict[str, BaseException]
        The failure of each device that did not connect, by kind.
    """

    def __init__(self, errors: Mapping[str, BaseException]) -> None:
        self.errors: dict[str, BaseException] = dict(errors)
        names = ", ".join(f"{kind} ({exc})" for kind, exc in self.errors.items())
        device = next(iter(self.errors)) if len(self.errors) == 1 else "station"
        super().__init__(
            f"{len(self.errors)} device(s) did not connect: {names}",
            device=device,
            hint="fix the named devices (power, cable, URL in station.yaml), then reset",
        )


class DeviceSet(dict[str, Any]):
    """The station's devices by kind (``"scanner"``, ``"psd"``, ``"camera"``, ``"lfg"``, ...).

    A ``dict`` of :class:`Device` objects, so code that looks a device up by kind keeps
    working, plus the operations that concern all of them at once.
    """

    async def connect_all(
        self, *, timeout_s: float, kinds: Iterable[str] | None = None, reconnect: bool = False
    ) -> None:
        """Connect the devices (all, or ``kinds``) concurrently, each within ``timeout_s``.

        ``reconnect`` closes each device first (after a fault the link may be half open).

        Raises
        ------
        DevicesNotConnectedError
            Naming every device that failed, with its own error in ``errors``. The other
            devices are connected nonetheless.
        """
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        names = list(self) if kinds is None else [k for k in kinds if k in self]

        async def one(kind: str) -> None:
            dev = self[kind]
            if reconnect:
                try:
                    await dev.close()
                except Exception as exc:  # a half-open link may fail to close; connect anyway
                    _log.debug("%s: close before reconnect failed: %s", kind, exc)
            # The driver applies timeout_s to each step; the outer bound keeps a driver
            # that ignores it from holding the station's start-up forever.
            async with asyncio.timeout(timeout_s * 2 + 1.0):
                await dev.connect(timeout_s=timeout_s)

        results = await asyncio.gather(*(one(k) for k in names), return_exceptions=True)
        errors: dict[str, BaseException] = {}
        for kind, result in zip(names, results, strict=True):
            if isinstance(result, asyncio.CancelledError):
                raise result
            if isinstance(result, TimeoutError):
                result = DeviceError(f"connect did not finish within {timeout_s * 2 + 1.0:g} s",
                                     device=kind, code="timeout",
                                     hint="check that the device is powered and reachable")
            if isinstance(result, BaseException):
                errors[kind] = result
        if errors:
            raise DevicesNotConnectedError(errors)

    async def make_safe_all(self) -> None:
        """``stop(success=False)`` on every device at once (laser off, displays dark).

        Never raises: a device that fails to stop is logged, the others still stop.
        """
        results = await asyncio.gather(*(d.stop(success=False) for d in self.values()),
                                       return_exceptions=True)
        for kind, result in zip(list(self), results, strict=True):
            if isinstance(result, BaseException):
                _log.warning("%s: stop(success=False) failed: %s", kind, result)

    async def close_all(self) -> None:
        """Close every device at once. Never raises (failures are logged)."""
        results = await asyncio.gather(*(d.close() for d in self.values()),
                                       return_exceptions=True)
        for kind, result in zip(list(self), results, strict=True):
            if isinstance(result, BaseException):
                _log.warning("%s: close failed: %s", kind, result)

    def status(self) -> dict[str, bool]:
        """``{kind: connected}`` for logs and health answers."""
        return {kind: bool(getattr(dev, "connected", False)) for kind, dev in self.items()}

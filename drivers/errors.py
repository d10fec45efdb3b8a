"""The station's one exception tree.

Every error says what failed, on which device, and what to do about it, so an
operator reading a log line or an HTTP error body can act without a debugger.
``drivers`` owns the root because it is the lowest layer that raises; the
``station`` package adds its own subclasses (state, recipe, queue errors) under
the same root. The pipeline raises plain ``ValueError`` for bad arrays, as
numpy-style libraries do; the station wraps those when a job fails.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "AcquisitionError",
    "ConnectionLostError",
    "DeviceConfigError",
    "DeviceError",
    "DeviceFaultError",
    "DeviceTimeoutError",
    "NotConnectedError",
    "ProtocolError",
    "StationError",
]


class StationError(Exception):
    """Root of every error the station raises on purpose.

    Parameters
    ----------
    message : str
        What failed, with the offending value and the limit where there is one.
    device : str, optional
        Name of the device (``"scanner"``, ``"psd"``, ``"camera"``, ``"lfg"``) or
        subsystem the error belongs to.
    hint : str, optional
        What the operator or integrator should do next.
    code : str, optional
        A stable machine-readable code (for condition lists and HTTP bodies).
    """

    default_code = "station_error"

    def __init__(
        self,
        message: str,
        *,
        device: str | None = None,
        hint: str | None = None,
        code: str | None = None,
    ) -> None:
        self.message = message
        self.device = device
        self.hint = hint
        self.code = code or self.default_code
        super().__init__(str(self))

    def __str__(self) -> str:
        text = f"{self.device}: {self.message}" if self.device else self.message
        if self.hint:
            text = f"{text} — {self.hint}"
        return text

    def to_dict(self) -> dict[str, str | None]:
        """JSON-ready form for REST error bodies and condition records."""
        return {
            "code": self.code,
            "device": self.device,
            "message": self.message,
            "hint": self.hint,
        }


class DeviceError(StationError):
    """A device could not do what was asked."""

    default_code = "device_error"


class NotConnectedError(DeviceError):
    """The device was never reached, or is used before ``connect``."""

    default_code = "not_connected"


class DeviceTimeoutError(DeviceError):
    """The device did not answer within the explicit timeout."""

    default_code = "timeout"


class ConnectionLostError(DeviceError):
    """The link dropped while the device was in use (unplugged, reset, killed)."""

    default_code = "connection_lost"


class ProtocolError(DeviceError):
    """Bytes on the wire did not form a valid message (bad CRC, length, type).

    A stream decoder (:class:`drivers.link.FrameCodec`) raising it from ``feed`` puts
    the good frames it decoded before the bad bytes in ``frames``.
    """

    default_code = "protocol_error"

    def __init__(self, message: str, **where: str | None) -> None:
        self.frames: list[Any] = []
        super().__init__(message, **where)


class DeviceFaultError(DeviceError):
    """The device answered with an error of its own (an ERROR frame, a Modbus exception).

    Parameters
    ----------
    message, device, hint, code
        As for :class:`StationError` (``device``, ``hint`` and ``code`` by keyword).
    device_code : int, optional
        The device's own fault number: the scanner's ERROR code, the Modbus exception
        code of the PSD, the generator's ERR code. ``None`` when the device sent none.
    """

    default_code = "device_fault"

    def __init__(self, message: str, *, device_code: int | None = None,
                 **where: str | None) -> None:
        self.device_code = device_code
        super().__init__(message, **where)

    # The names the drivers used before the one ``device_code`` (read-only aliases).
    @property
    def modbus_exception(self) -> int | None:
        """The Modbus exception code (PSD); the same as :attr:`device_code`."""
        return self.device_code

    @property
    def error_code(self) -> int | None:
        """The generator's ERR code (LFG); the same as :attr:`device_code`."""
        return self.device_code


class AcquisitionError(DeviceError):
    """An acquisition ended incomplete: missing or duplicate lines, aborted scan."""

    default_code = "acquisition_incomplete"


class DeviceConfigError(DeviceError):
    """A requested setting is outside what the device supports."""

    default_code = "device_config"

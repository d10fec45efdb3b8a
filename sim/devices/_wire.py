"""What a simulated scanner session sends: bytes, a stall, or a disconnect.

The serial/TCP servers (:mod:`sim.devices.scanner`) and the pyusb backend
(:mod:`sim.devices._usb_backend`) both play these actions out on their transport.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Action", "Disconnect", "Stall"]


@dataclass(frozen=True, slots=True)
class Stall:
    """Send nothing for ``seconds``."""

    seconds: float


@dataclass(frozen=True, slots=True)
class Disconnect:
    """Drop the connection (unplug the cable)."""


Action = bytes | Stall | Disconnect

"""Multi-channel LED light controller (dark-field sources of the fusion station).

``codec`` (sans-IO ASCII lines), ``transport`` (TCP), ``device``
(``LightController``); the wire format is ``PROTOCOL.md``.
"""

from .device import LightController, LightInfo, LightStatus

__all__ = ["LightController", "LightInfo", "LightStatus"]

"""TCP transport of the light-field generator: the shared byte pipe with the
generator's own hints.

The generator app listens on TCP (thesis 3.3: WLAN or USB tethering to a
smartphone). Framing and request matching live in ``codec`` and ``device``.
"""

from __future__ import annotations

from drivers.tcp import TcpTransport as _Tcp

__all__ = ["READ_CHUNK", "TcpTransport"]

READ_CHUNK = 1 << 16


class TcpTransport(_Tcp):
    """One TCP connection to the generator app at ``host:port``."""

    read_chunk = READ_CHUNK
    peer = "the peer"
    hint_timeout = "check that the display app is running and the address is right"
    hint_refused = "start the display app (or the simulator) and check host and port"
    hint_lost = "the display app closed or reset the connection; reconnect with connect()"

    def __init__(self, host: str, port: int, *, name: str = "lfg") -> None:
        super().__init__(host, port, name=name)

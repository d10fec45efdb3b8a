"""TCP transport of the LED light controller: the shared byte pipe with the
controller's own hints. Framing lives in ``codec``."""

from __future__ import annotations

from drivers.tcp import TcpTransport as _Tcp

__all__ = ["TcpTransport"]


class TcpTransport(_Tcp):
    """One TCP connection to the light controller at ``host:port``."""

    read_chunk = 4096
    peer = "the controller"
    hint_timeout = "check the controller's power, network cable and IP address"
    hint_refused = "power the light controller (or start the simulator); check host and port"
    hint_lost = ("the controller reset or the cable was pulled (it switches all channels off); "
                 "reconnect with connect()")

    def __init__(self, host: str, port: int, *, name: str = "light") -> None:
        super().__init__(host, port, name=name)

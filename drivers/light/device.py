"""Async client of a multi-channel LED light controller (``PROTOCOL.md``).

``LightController`` switches the dark-field sources of the fusion station
(thesis Sec. 6.3): one channel lit per camera frame. Design choices:

- One request in flight (a lock; PROTOCOL.md); the link engine of
  :mod:`drivers.link` (one reader task) hands each reply to the request with
  its sequence number, under an explicit timeout, and replies to requests
  given up on are dropped by number rather than taken for the next answer.
- A corrupted reply raises :class:`~drivers.errors.ProtocolError`; the line
  decoder resumes at the next line, so the connection stays usable.
- ``ER`` replies become :class:`~drivers.errors.DeviceFaultError` carrying the
  controller's code (``device_code``) and what to do; a channel fault means
  the controller has already switched every channel off.
- ``stop(success=False)`` sends ``AO`` (all off) and never raises.

It keeps the device contract of :mod:`drivers.base` (``name``, ``info`` None
while not connected, ``connected``, ``connect``, ``stop(success)``, ``close``).
"""

from __future__ import annotations

import asyncio
import itertools
import logging
from collections.abc import Iterable
from dataclasses import dataclass

from drivers.base import ConnectOnEnter
from drivers.errors import (
    ConnectionLostError,
    DeviceConfigError,
    DeviceFaultError,
    NotConnectedError,
    ProtocolError,
)
from drivers.link import LinkTrace, RequestLink
from drivers.tcp import tcp_address

from . import codec
from .codec import ErrorCode, Reply
from .transport import TcpTransport

__all__ = ["LightController", "LightInfo", "LightStatus"]

log = logging.getLogger(__name__)

_CODES = {int(c) for c in ErrorCode}
_HINTS: dict[ErrorCode | None, str] = {
    ErrorCode.CHANNEL_FAULT: "the controller switched every channel off; check the named "
    "channel's LED and cable, then clear_faults()",
    ErrorCode.FAULT_LATCHED: "a channel fault is latched; fix it and call clear_faults()",
    ErrorCode.OVER_TEMPERATURE: "let the controller cool, check its ventilation, then "
    "clear_faults()",
    ErrorCode.OUT_OF_RANGE: "use channels 1..C and intensities 0..100 %",
}


@dataclass(frozen=True)
class LightInfo:
    """What ``ID`` reports: model, number of channels, intensity ceiling, firmware."""

    model: str
    channels: int
    max_pct: float
    firmware: str


@dataclass(frozen=True)
class LightStatus:
    """What ``ST`` reports."""

    on: frozenset[int]
    faults: frozenset[int]
    last_fault: int
    temperature_c: float


def _fault_from(reply: Reply, device: str, what: str) -> DeviceFaultError:
    try:
        name = ErrorCode(reply.code).name
    except ValueError:
        name = f"code {reply.code}"
    return DeviceFaultError(
        f"{what} refused: {name} ({reply.text})",
        device=device,
        hint=_HINTS.get(ErrorCode(reply.code) if reply.code in _CODES else None,
                        "see drivers/light/PROTOCOL.md for the error codes"),
        device_code=int(reply.code),
    )


class LightController(ConnectOnEnter):
    """Client of one LED light controller.

    Parameters
    ----------
    host, port
        Address of the controller (the simulator listens on 127.0.0.1).
    name : str
        Device name in errors and logs.
    timeout_s : float
        Default reply timeout of each request, > 0.
    trace : LinkTrace, optional
        Hooks on every request and reply (none by default).
    """

    def __init__(
        self, host: str, port: int, *, name: str = "light", timeout_s: float = 1.0,
        trace: LinkTrace | None = None,
    ) -> None:
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        self.host = host
        self.port = int(port)
        self.name = name
        self.timeout_s = float(timeout_s)
        self._link: RequestLink[Reply] = RequestLink(
            name, key=lambda reply: reply.seq, notice=self._notice, trace=trace
        )
        self._lock = asyncio.Lock()
        self._seq = itertools.count(1)
        self._info: LightInfo | None = None

    @classmethod
    def from_url(cls, url: str, **kwargs) -> LightController:
        """``LightController.from_url("tcp://127.0.0.1:5000")`` (or ``"host:port"``)."""
        return cls(*tcp_address(url, "light controller"), **kwargs)

    @property
    def dropped_replies(self) -> int:
        """Late replies to requests given up on, dropped by sequence number."""
        return self._link.unmatched

    # -- state ---------------------------------------------------------------

    @property
    def info(self) -> LightInfo | None:
        """What ``connect`` read; None while not connected."""
        return self._info if self.connected else None

    @property
    def connected(self) -> bool:
        return self._link.connected

    def _need_info(self) -> LightInfo:
        self._link.check()
        if self._info is None:
            raise NotConnectedError("not connected", device=self.name, hint="call connect() first")
        return self._info

    # -- connection ------------------------------------------------------------

    async def connect(self, timeout_s: float = 5.0) -> LightInfo:
        """Open the connection (closing an old one) and read ``ID``."""
        await self.close()
        transport = TcpTransport(self.host, self.port, name=self.name)
        await transport.open(timeout_s)
        self._link.start(transport, codec.LineDecoder(codec.decode_reply))
        try:
            fields = await self._request("ID", timeout_s=timeout_s)
            if len(fields) != 4:
                raise ProtocolError(
                    f"ID answered with {len(fields)} fields, expected 4",
                    device=self.name,
                    hint="the peer is not a light controller of this protocol",
                )
            try:
                info = LightInfo(fields[0], int(fields[1]), float(fields[2]), fields[3])
            except ValueError as exc:
                raise ProtocolError(f"ID fields unreadable: {fields}", device=self.name) from exc
            if not 1 <= info.channels <= codec.MAX_CHANNELS:
                raise ProtocolError(
                    f"controller reports {info.channels} channels, outside 1..{codec.MAX_CHANNELS}",
                    device=self.name,
                )
        except BaseException:
            await self.close()
            raise
        self._info = info
        log.info("%s: connected to %s:%d, %s", self.name, self.host, self.port, info)
        return info

    async def close(self) -> None:
        """All channels off (where the link still works), close the socket. Idempotent.

        The controller also switches off when the connection drops (PROTOCOL.md "Safety").
        """
        if self.connected:
            try:
                await self.all_off(timeout_s=min(self.timeout_s, 0.5))
            except Exception as exc:  # closing must not fail on a dying link
                log.debug("%s: all off before close failed: %s", self.name, exc)
        self._info = None
        await self._link.close()

    async def stop(self, success: bool = True) -> None:
        """``success=False``: make safe, i.e. all channels off. Never raises."""
        if success:
            return
        try:
            if not self.connected:
                # A dropped link already made the controller safe (PROTOCOL.md "Safety");
                # try once more on a fresh connection in case only our side failed.
                await self.connect(timeout_s=min(self.timeout_s, 1.0))
            await self.all_off(timeout_s=min(self.timeout_s, 1.0))
        except Exception as exc:  # a safety call must not mask the original fault
            log.warning("%s: could not switch all channels off on stop: %s", self.name, exc)

    # -- commands ------------------------------------------------------------

    def _channel(self, ch: int) -> int:
        info = self._need_info()
        if int(ch) != ch or not 1 <= int(ch) <= info.channels:
            raise DeviceConfigError(
                f"channel {ch} outside 1..{info.channels}",
                device=self.name,
                hint="channels are numbered from 1",
            )
        return int(ch)

    async def set_intensity(self, channel: int, pct: float, *, timeout_s: float | None = None):
        """Set one channel's intensity in percent of its rated current (0..max_pct)."""
        ch = self._channel(channel)
        info = self._need_info()
        if not (0.0 <= float(pct) <= info.max_pct):
            raise DeviceConfigError(
                f"intensity {pct} % outside 0..{info.max_pct} %", device=self.name
            )
        await self._request("SI", ch, f"{float(pct):.1f}", timeout_s=timeout_s)

    async def set_pulse(
        self, channel: int, width_us: int, delay_us: int = 0, *, timeout_s: float | None = None
    ) -> None:
        """Pulse width (1..100000 µs) and delay (0..100000 µs) of a channel's trigger."""
        ch = self._channel(channel)
        if not (1 <= int(width_us) <= 100_000 and 0 <= int(delay_us) <= 100_000):
            raise DeviceConfigError(
                f"pulse width {width_us} µs / delay {delay_us} µs outside 1..100000 / 0..100000",
                device=self.name,
            )
        await self._request("SP", ch, int(width_us), int(delay_us), timeout_s=timeout_s)

    async def enable(
        self, channels: Iterable[int], *, timeout_s: float | None = None
    ) -> frozenset[int]:
        """Light exactly ``channels`` continuously (every other channel off); returns them."""
        info = self._need_info()
        chans = [self._channel(c) for c in channels]
        fields = await self._request("EN", codec.format_mask(chans, info.channels),
                                     timeout_s=timeout_s)
        return self._echo(fields, set(chans), "EN")

    async def trigger(
        self, channels: Iterable[int], *, timeout_s: float | None = None
    ) -> frozenset[int]:
        """Fire one pulse on ``channels``."""
        info = self._need_info()
        chans = [self._channel(c) for c in channels]
        fields = await self._request("TR", codec.format_mask(chans, info.channels),
                                     timeout_s=timeout_s)
        return self._echo(fields, set(chans), "TR")

    async def all_off(self, *, timeout_s: float | None = None) -> None:
        """Every channel dark (the safe state)."""
        await self._request("AO", timeout_s=timeout_s)

    async def status(self, *, timeout_s: float | None = None) -> LightStatus:
        info = self._need_info()
        fields = await self._request("ST", timeout_s=timeout_s)
        if len(fields) != 4:
            raise ProtocolError(f"ST answered with {len(fields)} fields, expected 4",
                                device=self.name)
        try:
            return LightStatus(
                on=codec.parse_mask(fields[0], info.channels),
                faults=codec.parse_mask(fields[1], info.channels),
                last_fault=int(fields[2]),
                temperature_c=float(fields[3]),
            )
        except ValueError as exc:
            raise ProtocolError(f"ST fields unreadable: {fields}", device=self.name) from exc

    async def clear_faults(self, *, timeout_s: float | None = None) -> None:
        await self._request("CF", timeout_s=timeout_s)

    # -- internals -------------------------------------------------------------

    def _echo(self, fields: tuple[str, ...], want: set[int], what: str) -> frozenset[int]:
        info = self._need_info()
        if len(fields) != 1:
            raise ProtocolError(f"{what} answered with {len(fields)} fields", device=self.name)
        got = codec.parse_mask(fields[0], info.channels)
        if got != want:
            raise ProtocolError(
                f"{what} echoed channels {sorted(got)}, asked for {sorted(want)}",
                device=self.name,
                hint="the reply was garbled or belongs to another client; retry",
            )
        return got

    async def _request(self, command: str, *args: object, timeout_s: float | None = None):
        self._link.check()
        timeout = self.timeout_s if timeout_s is None else float(timeout_s)
        async with self._lock:
            seq = next(self._seq) % (codec.MAX_SEQ + 1)
            line = codec.encode_request(seq, command, *args)
            try:
                reply = await self._link.request(
                    line, seq, what=command, timeout_s=timeout,
                    hint="the controller is busy or hung; check it and reconnect",
                )
            except ConnectionLostError as exc:
                self._link.fail(exc)
                await self.close()
                raise
        if not reply.ok:
            raise _fault_from(reply, self.name, command)
        return reply.fields

    def _notice(self, reply: Reply) -> bool:
        """Take the controller's "bad frame" notice (seq 0): it fails the request in flight."""
        if reply.seq == 0 and not reply.ok and reply.code == ErrorCode.BAD_FRAME:
            self._link.fail_pending(ProtocolError(
                f"the controller could not read our request: {reply.text}",
                device=self.name,
                hint="the request was damaged on the wire; retry",
            ))
            return True
        return False

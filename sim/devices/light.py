"""Simulated multi-channel LED light controller on 127.0.0.1 (``drivers/light/PROTOCOL.md``).

An asyncio TCP server speaking the driver's own codec. Its state is the
light: ``.output`` is a float32 (C,) vector, each channel's radiance relative
to full intensity (0 = off), which the simulated camera reads as the emitter
pattern ``p`` of ``image = T·p`` for the dark-field transport matrix (one
column per source). Intensity drift per channel (``drift``) multiplies it, for
the stability sweeps.

Faults (``.faults``, seeded), armed for the next request(s): TCP reset
(disconnect), stall (requests swallowed: the client times out), corrupted
reply bytes, and a channel fault (the named channel's LED opens when next
lit: the controller switches every channel off, latches the fault and
answers ``ER 20``). Whatever happens, a dropped connection also switches
everything off (PROTOCOL.md "Safety").
"""

from __future__ import annotations

import asyncio
import logging
from collections import Counter
from collections.abc import Callable

import numpy as np

from drivers.errors import ProtocolError
from drivers.light import codec
from drivers.light.codec import ErrorCode, Reply, Request
from sim.devices._server import FramedServer

__all__ = ["LightFaults", "LightSimulator"]

log = logging.getLogger(__name__)


class LightFaults:
    """Fault injection for :class:`LightSimulator`."""

    def __init__(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        self.reset_requests = 0
        self.stalled = False
        self.corrupt_replies = 0
        self.open_channels: set[int] = set()

    def reset_next(self, n: int = 1) -> None:
        """Answer the next ``n`` requests by resetting the connection (RST)."""
        self.reset_requests += int(n)

    def stall(self) -> None:
        """Swallow requests unanswered until :meth:`unstall`."""
        self.stalled = True

    def unstall(self) -> None:
        self.stalled = False

    def corrupt_next(self, n: int = 1) -> None:
        """Flip one random byte (seeded) in each of the next ``n`` replies."""
        self.corrupt_replies += int(n)

    def channel_fault(self, channel: int) -> None:
        """The LED of ``channel`` is open: the next ``EN``/``TR`` lighting it faults."""
        self.open_channels.add(int(channel))

    def add(self, kind: str, **kwargs) -> None:
        """Arm a fault by name (``SimBench.inject_fault("light", kind, ...)``): ``disconnect``,
        ``stall``, ``corrupt`` (``n``) or ``channel_fault`` (``channel``)."""
        if kind == "disconnect":
            self.reset_next(int(kwargs.get("n", 1)))
        elif kind == "stall":
            self.stall()
        elif kind == "corrupt":
            self.corrupt_next(int(kwargs.get("n", 1)))
        elif kind == "channel_fault":
            self.channel_fault(int(kwargs["channel"]))
        else:
            raise ValueError(f"unknown light fault {kind!r}; known: disconnect, stall, "
                             "corrupt, channel_fault")

    def clear(self) -> None:
        self.reset_requests = 0
        self.stalled = False
        self.corrupt_replies = 0
        self.open_channels.clear()

    def _mangle(self, reply: bytes) -> bytes:
        if not self.corrupt_replies:
            return reply
        self.corrupt_replies -= 1
        buf = bytearray(reply)
        # Keep the terminator, so the damage shows as one bad line, as on a real link.
        pos = int(self._rng.integers(0, max(1, len(buf) - 2)))
        buf[pos] ^= int(self._rng.integers(1, 128))
        return bytes(buf)


class LightSimulator(FramedServer):
    """LED light controller with ``channels`` outputs.

    Parameters
    ----------
    channels : int
        Number of outputs C (1..32).
    seed : int
        Seed of the fault injection.
    model : str
        Name reported by ``ID`` (no spaces).
    """

    def __init__(self, channels: int = 20, *, seed: int = 0, model: str = "LFI-LED32") -> None:
        if not 1 <= int(channels) <= codec.MAX_CHANNELS:
            raise ValueError(f"channels must be 1..{codec.MAX_CHANNELS}, got {channels}")
        if " " in model:
            raise ValueError("model must not contain spaces")
        super().__init__()
        self.channels = int(channels)
        self.model = model
        self.firmware = "1.0.0"
        self.faults = LightFaults(seed)
        self.intensity_pct = np.full(self.channels, 100.0, dtype=np.float64)
        self.pulse_us = np.full((self.channels, 2), (1000, 0), dtype=np.int64)
        #: Per-channel multiplicative drift of the emitted radiance (stability sweeps).
        self.drift = np.ones(self.channels, dtype=np.float64)
        self.temperature_c = 31.5
        self._on: frozenset[int] = frozenset()
        self._strobe: frozenset[int] = frozenset()
        self.latched: frozenset[int] = frozenset()
        self.last_fault = 0
        self.requests: Counter[str] = Counter()
        self.switches = 0
        self._callbacks: list[Callable[[np.ndarray], None]] = []

    # -- state -----------------------------------------------------------------


    @property
    def lit(self) -> frozenset[int]:
        """Channels emitting now (continuous and a latched pulse)."""
        return self._on | self._strobe

    @property
    def output(self) -> np.ndarray:
        """Radiance per channel relative to full intensity, float32 (C,)."""
        out = np.zeros(self.channels, dtype=np.float32)
        for ch in self.lit:
            out[ch - 1] = self.intensity_pct[ch - 1] / 100.0 * self.drift[ch - 1]
        return out

    def set_channels(self, channels: int) -> None:
        """Serve another number of outputs (all dark); clients re-read ``ID`` on connect."""
        if not 1 <= int(channels) <= codec.MAX_CHANNELS:
            raise ValueError(f"channels must be 1..{codec.MAX_CHANNELS}, got {channels}")
        self.channels = int(channels)
        self.intensity_pct = np.full(self.channels, 100.0, dtype=np.float64)
        self.pulse_us = np.full((self.channels, 2), (1000, 0), dtype=np.int64)
        self.drift = np.ones(self.channels, dtype=np.float64)
        self.latched = frozenset()
        self.safe()

    def on_change(self, callback: Callable[[np.ndarray], None]) -> Callable[[], None]:
        self._callbacks.append(callback)
        return lambda: self._callbacks.remove(callback)

    def _set(self, on: frozenset[int], strobe: frozenset[int] = frozenset()) -> None:
        self._on, self._strobe = on, strobe
        self.switches += 1
        out = self.output
        for cb in list(self._callbacks):
            cb(out)

    def safe(self) -> None:
        """All channels off."""
        self._set(frozenset())

    # -- server ----------------------------------------------------------------

    read_chunk = 4096

    def _decoder(self) -> codec.LineDecoder[Request]:
        return codec.LineDecoder(codec.decode_request)

    def _bad_frame(self, exc: ProtocolError) -> bytes:
        return codec.encode_reply(Reply(0, False, code=ErrorCode.BAD_FRAME, text=exc.message))

    def _disconnected(self) -> None:
        # A client that vanishes must not leave lamps on.
        self.safe()

    async def _serve(self, req: Request, writer: asyncio.StreamWriter) -> bool:
        self.requests[req.command] += 1
        if self.faults.reset_requests:
            self.faults.reset_requests -= 1
            self._reset(writer)
            return False
        if self.faults.stalled:
            return True
        reply = self._execute(req)
        await self._send(writer, codec.encode_reply(reply))
        return True

    # -- commands --------------------------------------------------------------

    def _execute(self, req: Request) -> Reply:
        def ok(*fields: str) -> Reply:
            return Reply(req.seq, True, tuple(fields))

        def err(code: ErrorCode, text: str) -> Reply:
            return Reply(req.seq, False, code=int(code), text=text)

        n_args = codec.COMMANDS.get(req.command)
        if n_args is None:
            return err(ErrorCode.UNKNOWN_COMMAND, f"unknown command {req.command[:8]}")
        if len(req.args) != n_args:
            return err(ErrorCode.BAD_ARGUMENT, f"{req.command} takes {n_args} argument(s)")

        def channel(text: str) -> int | None:
            return int(text) if text.isdigit() and 1 <= int(text) <= self.channels else None

        try:
            if req.command == "ID":
                return ok(self.model, str(self.channels), "100.0", self.firmware)
            if req.command == "ST":
                on = codec.format_mask(sorted(self.lit), self.channels)
                faults = codec.format_mask(sorted(self.latched), self.channels)
                return ok(on, faults, str(self.last_fault), f"{self.temperature_c:.1f}")
            if req.command == "AO":
                self.safe()
                return ok()
            if req.command == "CF":
                self.latched = frozenset()
                self.last_fault = 0
                return ok()
            if req.command == "SI":
                ch = channel(req.args[0])
                pct = float(req.args[1])
                if ch is None or not (0.0 <= pct <= 100.0):
                    return err(ErrorCode.OUT_OF_RANGE, "channel or intensity out of range")
                self.intensity_pct[ch - 1] = round(pct, 1)
                if ch in self.lit:
                    self._set(self._on, self._strobe)
                return ok()
            if req.command == "SP":
                ch = channel(req.args[0])
                width, delay = int(req.args[1]), int(req.args[2])
                if ch is None or not (1 <= width <= 100_000 and 0 <= delay <= 100_000):
                    return err(ErrorCode.OUT_OF_RANGE, "channel or pulse time out of range")
                self.pulse_us[ch - 1] = (width, delay)
                return ok()
            if req.command in ("EN", "TR"):
                chans = codec.parse_mask(req.args[0], self.channels)
                if self.latched:
                    return err(ErrorCode.FAULT_LATCHED,
                               f"fault latched on channel(s) {sorted(self.latched)}")
                broken = chans & self.faults.open_channels
                if broken:
                    self.latched = frozenset(broken)
                    self.last_fault = int(ErrorCode.CHANNEL_FAULT)
                    self.safe()
                    return err(ErrorCode.CHANNEL_FAULT,
                               f"channel {min(broken)} open circuit, all channels off")
                if req.command == "EN":
                    self._set(frozenset(chans))
                else:
                    self._set(self._on, frozenset(chans))
                return ok(codec.format_mask(sorted(chans), self.channels))
        except (ValueError, ProtocolError):
            return err(ErrorCode.BAD_ARGUMENT, f"bad arguments to {req.command}")
        return err(ErrorCode.UNKNOWN_COMMAND, req.command)

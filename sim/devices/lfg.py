"""Simulated light-field generator: the display app of thesis 3.3 on 127.0.0.1.

An asyncio TCP server that speaks ``drivers/lfg/PROTOCOL.md`` through the
driver's own codec, so tests exercise the real client end to end. Its state is
the display: ``.display`` is a float32 (V, U) image in 0..1 (grey level / 255)
that the simulated camera reads as the emitter pattern ``p`` of ``T·p``; grey
level ``g`` shows as ``LEVELS[g] = g / 255`` (a linear display).
Patterns are drawn with ``drivers.lfg.patterns``, the same definition the
driver documents and the camera methods decode.

Each accepted change replaces ``.display`` with a new read-only array (old
references stay valid snapshots) and bumps ``display_seq``, which the ACK
returns, so a caller can tell which frame a camera exposure saw.

Faults (``.faults``, seeded): TCP reset on the next request, stall (requests
are swallowed unanswered and unexecuted, as by a frozen app), lost and
duplicated replies, corrupted reply bytes, garbage before a reply, and ERR
replies with a chosen code.
"""

from __future__ import annotations

import asyncio
import logging
from collections import Counter
from collections.abc import Callable

import numpy as np

from drivers.errors import ProtocolError
from drivers.lfg import codec
from drivers.lfg.codec import ErrorCode, MsgType
from drivers.lfg.patterns import n_bits, stripe_pattern
from sim.devices._server import FramedServer

__all__ = ["LfgFaults", "LfgSimulator"]

log = logging.getLogger(__name__)

ChangeCallback = Callable[[np.ndarray, int], None]

# Grey level -> relative radiance; a linear display (gamma is the app's business).
LEVELS = np.arange(256, dtype=np.float32) / np.float32(255)


class LfgFaults:
    """Fault injection for :class:`LfgSimulator`; every fault is armed for the next request(s)."""

    def __init__(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        self.reset_requests = 0
        self.stalled = False
        self.corrupt_replies = 0
        self.corrupt_bytes = 1
        self.garbage_bytes = 0
        self.error_replies: list[tuple[int, str]] = []
        self.drop_replies = 0
        self.duplicate_replies = 0

    def reset_next(self, n: int = 1) -> None:
        """Answer the next ``n`` requests by resetting the TCP connection (RST)."""
        self.reset_requests += n

    def stall(self) -> None:
        """Freeze: read requests but neither execute nor answer them, until :meth:`unstall`."""
        self.stalled = True

    def unstall(self) -> None:
        self.stalled = False

    def corrupt_next(self, n: int = 1, *, nbytes: int = 1) -> None:
        """Flip ``nbytes`` random bytes (seeded) in each of the next ``n`` replies."""
        self.corrupt_replies += n
        self.corrupt_bytes = max(1, nbytes)

    def drop_next(self, n: int = 1) -> None:
        """Execute the next ``n`` requests but lose their replies."""
        self.drop_replies += n

    def duplicate_next(self, n: int = 1) -> None:
        """Send each of the next ``n`` replies twice."""
        self.duplicate_replies += n

    def garbage_next(self, nbytes: int = 16) -> None:
        """Send ``nbytes`` random bytes (seeded) before the next reply."""
        self.garbage_bytes += nbytes

    def error_next(
        self, code: int = ErrorCode.DISPLAY_FAULT, n: int = 1, message: str = "injected fault"
    ) -> None:
        """Refuse the next ``n`` requests with ERR ``code`` (the display stays unchanged)."""
        self.error_replies.extend([(int(code), message)] * n)

    def clear(self) -> None:
        """Disarm every fault."""
        self.reset_requests = 0
        self.stalled = False
        self.corrupt_replies = 0
        self.garbage_bytes = 0
        self.error_replies.clear()
        self.drop_replies = 0
        self.duplicate_replies = 0

    def _mangle(self, reply: bytes) -> bytes:
        if self.corrupt_replies:
            self.corrupt_replies -= 1
            buf = bytearray(reply)
            pos = self._rng.choice(len(buf), size=min(self.corrupt_bytes, len(buf)), replace=False)
            for p in pos:
                buf[int(p)] ^= int(self._rng.integers(1, 256))
            reply = bytes(buf)
        if self.garbage_bytes:
            garbage = self._rng.integers(0, 256, self.garbage_bytes, dtype=np.uint8).tobytes()
            self.garbage_bytes = 0
            reply = garbage + reply
        return reply


class LfgSimulator(FramedServer):
    """Light-field generator display app on 127.0.0.1.

    Parameters
    ----------
    display : (V, U)
        Display size in pixels (rows, columns); the thesis prototype is 3840 x 2160.
    lens_grid : (rows, cols)
        Number of microlenses (prototype: 100 x 100).
    lens_pitch_px : float
        Microlens pitch in display pixels (prototype: about 10).
    f_ml_mm : float
        Microlens focal length (prototype: 3.0 mm).
    seed : int
        Seed of the fault injection.
    model : str
        Name reported in INFO.
    ack_delay_s : float
        Delay before each ACK, standing in for the display's refresh.
    """

    def __init__(
        self,
        display: tuple[int, int] = (1080, 1920),
        lens_grid: tuple[int, int] = (100, 100),
        lens_pitch_px: float = 10.0,
        f_ml_mm: float = 3.0,
        *,
        seed: int = 0,
        model: str = "lfinspect LFG simulator",
        ack_delay_s: float = 0.0,
    ) -> None:
        v_len, u_len = (int(x) for x in display)
        if not (1 <= v_len <= codec.MAX_DISPLAY_SIDE and 1 <= u_len <= codec.MAX_DISPLAY_SIDE):
            raise ValueError(f"display {display} outside 1..{codec.MAX_DISPLAY_SIDE} per side")
        if lens_pitch_px <= 0 or f_ml_mm <= 0:
            raise ValueError(
                f"lens_pitch_px and f_ml_mm must be > 0, got {lens_pitch_px}, {f_ml_mm}"
            )
        super().__init__()
        self.shape = (v_len, u_len)
        self.lens_grid = (int(lens_grid[0]), int(lens_grid[1]))
        self.lens_pitch_px = float(lens_pitch_px)
        self.f_ml_mm = float(f_ml_mm)
        self.model = model
        self.ack_delay_s = float(ack_delay_s)
        self.faults = LfgFaults(seed)
        self.display_seq = 0
        self.requests: Counter[str] = Counter()
        self._display = self._freeze(np.zeros(self.shape, dtype=np.float32))
        self._callbacks: list[ChangeCallback] = []

    # -- state -----------------------------------------------------------------

    @property
    def display(self) -> np.ndarray:
        """Current pattern, float32 (V, U) in 0..1, read-only."""
        return self._display


    def on_change(self, callback: ChangeCallback) -> Callable[[], None]:
        """Call ``callback(display, display_seq)`` after every change; returns an unsubscribe."""
        self._callbacks.append(callback)
        return lambda: self._callbacks.remove(callback)

    def set_geometry(
        self,
        display: tuple[int, int],
        lens_grid: tuple[int, int] | None = None,
        lens_pitch_px: float | None = None,
        f_ml_mm: float | None = None,
    ) -> None:
        """Serve another display geometry (the bench's camera setups use the same display
        app for the generator, a plain programmable display and the schlieren collimator's
        display); the display goes dark and INFO reports the new geometry, so a client
        re-reads it with ``connect()``."""
        v_len, u_len = (int(x) for x in display)
        if not (1 <= v_len <= codec.MAX_DISPLAY_SIDE and 1 <= u_len <= codec.MAX_DISPLAY_SIDE):
            raise ValueError(f"display {display} outside 1..{codec.MAX_DISPLAY_SIDE} per side")
        self.shape = (v_len, u_len)
        if lens_grid is not None:
            self.lens_grid = (int(lens_grid[0]), int(lens_grid[1]))
        if lens_pitch_px is not None:
            self.lens_pitch_px = float(lens_pitch_px)
        if f_ml_mm is not None:
            self.f_ml_mm = float(f_ml_mm)
        self._show(np.zeros(self.shape, dtype=np.float32))

    @staticmethod
    def _freeze(a: np.ndarray) -> np.ndarray:
        a.flags.writeable = False
        return a

    def _show(self, image: np.ndarray) -> None:
        self._display = self._freeze(image.astype(np.float32, copy=False))
        self.display_seq = (self.display_seq + 1) & 0xFFFFFFFF
        for cb in list(self._callbacks):
            cb(self._display, self.display_seq)

    # -- server ----------------------------------------------------------------

    def _decoder(self) -> codec.FrameDecoder:
        return codec.FrameDecoder()

    def _bad_frame(self, exc: ProtocolError) -> bytes:
        return codec.encode_message(codec.Err(ErrorCode.BAD_FRAME, exc.message), 0)

    async def _serve(self, frame: codec.Frame, writer: asyncio.StreamWriter) -> bool:
        """Execute one request and answer it; False when the connection is to end."""
        faults = self.faults
        try:
            kind = MsgType(frame.type).name
        except ValueError:
            kind = f"0x{frame.type:02x}"
        self.requests[kind] += 1
        if faults.reset_requests:
            faults.reset_requests -= 1
            self._reset(writer)
            return False
        if faults.stalled:
            return True
        if faults.error_replies:
            code, text = faults.error_replies.pop(0)
            await self._send(writer, codec.encode_message(codec.Err(code, text), frame.request_id))
            return True
        try:
            msg = codec.decode_message(frame)
        except ProtocolError as exc:
            reply: codec.Message = codec.Err(ErrorCode.BAD_PAYLOAD, exc.message)
        else:
            reply = self._execute(msg)
        if isinstance(reply, codec.Ack) and self.ack_delay_s > 0:
            await asyncio.sleep(self.ack_delay_s)
        if faults.drop_replies:
            faults.drop_replies -= 1
            return True
        data = codec.encode_message(reply, frame.request_id)
        await self._send(writer, data)
        if faults.duplicate_replies:
            faults.duplicate_replies -= 1
            await self._send(writer, data)
        return True

    def _execute(self, msg: codec.Message) -> codec.Message:
        v_len, u_len = self.shape

        def ack() -> codec.Ack:
            return codec.Ack(int(codec.message_type(msg)), self.display_seq)

        def out_of_range(text: str) -> codec.Err:
            return codec.Err(ErrorCode.OUT_OF_RANGE, text)

        if isinstance(msg, codec.InfoRequest):
            return codec.InfoReply(
                self.shape, self.lens_grid, self.lens_pitch_px, self.f_ml_mm, self.model
            )
        if isinstance(msg, codec.Heartbeat):
            return ack()
        if isinstance(msg, codec.SetPixels):
            if msg.mask.shape != self.shape:
                return out_of_range(f"mask {msg.mask.shape} is not the display {self.shape}")
            self._show(np.where(msg.mask, LEVELS[msg.value], np.float32(0)))
            return ack()
        if isinstance(msg, codec.SetImage):
            if msg.image.shape != self.shape:
                return out_of_range(f"image {msg.image.shape} is not the display {self.shape}")
            self._show(LEVELS[msg.image])
            return ack()
        if isinstance(msg, codec.SetPattern):
            limit = n_bits(u_len if msg.axis == "u" else v_len)
            if msg.bit >= limit:
                return out_of_range(f"bit {msg.bit} >= {limit} code bits on axis {msg.axis}")
            lit = stripe_pattern(
                self.shape, kind=msg.kind, axis=msg.axis, bit=msg.bit, inverted=msg.inverted
            )
            self._show(np.where(lit, LEVELS[msg.value], np.float32(0)))
            return ack()
        if isinstance(msg, codec.Fill):
            self._show(np.full(self.shape, LEVELS[msg.value], dtype=np.float32))
            return ack()
        if isinstance(msg, codec.Clear):
            self._show(np.zeros(self.shape, dtype=np.float32))
            return ack()
        return codec.Err(ErrorCode.UNKNOWN_TYPE, f"{type(msg).__name__} is a reply, not a request")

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
import contextlib
import logging
import socket
import struct
from collections import Counter
from collections.abc import Callable

import numpy as np

from drivers.errors import ProtocolError
from drivers.lfg import codec
from drivers.lfg.codec import ErrorCode, MsgType
from drivers.lfg.patterns import n_bits, stripe_pattern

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


class LfgSimulator:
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
        self.shape = (v_len, u_len)
        self.lens_grid = (int(lens_grid[0]), int(lens_grid[1]))
        self.lens_pitch_px = float(lens_pitch_px)
        self.f_ml_mm = float(f_ml_mm)
        self.model = model
        self.ack_delay_s = float(ack_delay_s)
        self.faults = LfgFaults(seed)
        self.display_seq = 0
        self.requests: Counter[str] = Counter()
        self.connections = 0
        self._display = self._freeze(np.zeros(self.shape, dtype=np.float32))
        self._callbacks: list[ChangeCallback] = []
        self._server: asyncio.Server | None = None
        self._handlers: set[asyncio.Task] = set()
        self._writers: set[asyncio.StreamWriter] = set()
        self.host = "127.0.0.1"
        self.port = 0

    # -- state -----------------------------------------------------------------

    @property
    def display(self) -> np.ndarray:
        """Current pattern, float32 (V, U) in 0..1, read-only."""
        return self._display

    @property
    def url(self) -> str:
        return f"tcp://{self.host}:{self.port}"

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

    async def start(self) -> str:
        """Listen on 127.0.0.1, a free port; returns ``tcp://127.0.0.1:PORT``."""
        if self._server is not None:
            return self.url
        self._server = await asyncio.start_server(self._handle, self.host, 0)
        self.port = self._server.sockets[0].getsockname()[1]
        return self.url

    async def close(self) -> None:
        """Stop listening, drop every connection, end every handler task."""
        server, self._server = self._server, None
        if server is not None:
            server.close()
        for writer in list(self._writers):
            writer.transport.abort()
        # Aborted sockets end the handlers' reads; cancel only what still lingers.
        handlers = list(self._handlers)
        if handlers:
            _, lingering = await asyncio.wait(handlers, timeout=1.0)
            for task in lingering:
                task.cancel()
            await asyncio.gather(*lingering, return_exceptions=True)
        if server is not None:
            await server.wait_closed()

    async def __aenter__(self) -> LfgSimulator:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self._handlers.add(task)
        self._writers.add(writer)
        self.connections += 1
        decoder = codec.FrameDecoder()
        try:
            while True:
                data = await reader.read(1 << 16)
                if not data:
                    return
                decoder.feed(data)
                while True:
                    try:
                        frame = decoder.next_frame()
                    except ProtocolError as exc:
                        if not self.faults.stalled:
                            err = codec.Err(ErrorCode.BAD_FRAME, exc.message)
                            await self._send(writer, codec.encode_message(err, 0))
                        continue
                    if frame is None:
                        break
                    if not await self._serve(frame, writer):
                        return
        except (ConnectionError, OSError):
            return
        except asyncio.CancelledError:
            # asyncio.streams (3.11) reports a cancelled handler task as an error;
            # ending normally is the clean way out for a server-side handler.
            return
        finally:
            self._handlers.discard(task)
            self._writers.discard(writer)
            writer.transport.abort()

    async def _send(self, writer: asyncio.StreamWriter, data: bytes) -> None:
        writer.write(self.faults._mangle(data))
        await writer.drain()

    def _reset(self, writer: asyncio.StreamWriter) -> None:
        sock = writer.get_extra_info("socket")
        if sock is not None:
            # Linger 0 makes close() send RST, which the client sees as ECONNRESET.
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        writer.transport.abort()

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

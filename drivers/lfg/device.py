"""Async client of the light-field generator's display app (thesis 3.3).

``LfgClient`` speaks the protocol of ``PROTOCOL.md`` through ``codec`` and
``transport``. Design choices:

- Requests carry ids and may overlap; the link engine of :mod:`drivers.link`
  (one reader task) matches replies to waiting futures by id, so a late reply
  after a timeout is dropped instead of being taken for the answer to the next
  request.
- Every request has an explicit timeout. A heartbeat task probes the app every
  ``heartbeat_s``; if a probe goes unanswered the connection is declared dead,
  every waiting request fails with :class:`~drivers.errors.ConnectionLostError`
  and later calls fail fast until ``connect()`` is called again.
- A corrupted reply fails the requests then in flight with
  :class:`~drivers.errors.ProtocolError`; the decoder resynchronises, so the
  connection stays usable.
- ERR replies become :class:`~drivers.errors.DeviceFaultError` with the code's
  meaning and what to do.
- ``stop(success=False)`` darkens the display and never raises.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
from dataclasses import dataclass
from typing import Literal

import numpy as np

from drivers.base import ConnectOnEnter
from drivers.errors import (
    ConnectionLostError,
    DeviceConfigError,
    DeviceFaultError,
    DeviceTimeoutError,
    NotConnectedError,
    ProtocolError,
)
from drivers.link import LinkTrace, RequestLink
from drivers.tcp import tcp_address

from . import codec
from .codec import Ack, Encoding, Err, InfoReply, Message
from .patterns import n_bits
from .transport import TcpTransport

__all__ = ["LfgClient", "LfgInfo"]

log = logging.getLogger(__name__)

# Encoding a multi-megapixel mask takes milliseconds: do it off the event loop.
_THREAD_ENCODE_PIXELS = 1 << 20


@dataclass(frozen=True)
class LfgInfo:
    """Geometry of the generator (thesis 3.1).

    Attributes
    ----------
    display : (V, U)
        Display size in pixels: rows, columns.
    lens_grid : (rows, cols)
        Number of microlenses.
    lens_pitch_px : float
        Microlens pitch in display pixels (about the angular resolution A, Eq. 3.3).
    f_ml_mm : float
        Focal length of the microlenses, the display-to-array distance (Eq. 3.1).
    model : str
        Name the app reports.
    """

    display: tuple[int, int]
    lens_grid: tuple[int, int]
    lens_pitch_px: float
    f_ml_mm: float
    model: str = ""

    @property
    def code_bits(self) -> dict[str, int]:
        """Stripe patterns per axis, ``{"u": n_bits(U), "v": n_bits(V)}`` (Algorithm 3.1)."""
        return {"u": n_bits(self.display[1]), "v": n_bits(self.display[0])}


class LfgClient(ConnectOnEnter):
    """Client of one light-field generator.

    Parameters
    ----------
    host, port
        Address of the display app (the simulator listens on 127.0.0.1).
    name : str
        Device name used in errors and logs.
    timeout_s : float
        Default reply timeout of each request.
    heartbeat_s : float
        Period of the liveness probe; 0 disables it.
    trace : LinkTrace, optional
        Hooks on every request and reply (none by default).
    """

    def __init__(
        self,
        host: str,
        port: int,
        *,
        name: str = "lfg",
        timeout_s: float = 2.0,
        heartbeat_s: float = 1.0,
        trace: LinkTrace | None = None,
    ) -> None:
        if timeout_s <= 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        if heartbeat_s < 0:
            raise ValueError(f"heartbeat_s must be >= 0, got {heartbeat_s}")
        self.host = host
        self.port = int(port)
        self.name = name
        self.timeout_s = float(timeout_s)
        self.heartbeat_s = float(heartbeat_s)
        self._transport: TcpTransport | None = None
        self._link: RequestLink[codec.Frame] = RequestLink(
            name, key=lambda frame: frame.request_id, notice=self._notice, trace=trace
        )
        self._ids = itertools.count(1)
        self._heartbeat_task: asyncio.Task[None] | None = None
        self._info: LfgInfo | None = None
        self.display_seq = 0
        self.bad_frames_reported = 0  # ERR BAD_FRAME notices (request id 0) from the app
        self._bad_frame_text = ""

    @classmethod
    def from_url(cls, url: str, **kwargs) -> LfgClient:
        """``LfgClient.from_url("tcp://127.0.0.1:5000", timeout_s=...)`` (or ``"host:port"``)."""
        return cls(*tcp_address(url, "LFG"), **kwargs)

    @property
    def unmatched_replies(self) -> int:
        """Replies that answered no waiting request (late or duplicated), dropped."""
        return self._link.unmatched

    # -- state ---------------------------------------------------------------

    @property
    def info(self) -> LfgInfo | None:
        """Geometry read at ``connect``; ``None`` while not connected (never raises)."""
        return self._info if self.connected else None

    def _need_info(self) -> LfgInfo:
        """The geometry, or ``NotConnectedError`` before any I/O."""
        if self._info is None:
            raise NotConnectedError(
                "no generator info yet", device=self.name, hint="call connect() first"
            )
        return self._info

    @property
    def connected(self) -> bool:
        return self._link.connected

    # -- connection ------------------------------------------------------------

    async def connect(self, timeout_s: float = 5.0) -> LfgInfo:
        """Open the connection (closing an old one), read INFO, start the heartbeat."""
        await self.close()
        transport = TcpTransport(self.host, self.port, name=self.name)
        await transport.open(timeout_s)
        self._transport = transport
        self._link.start(transport, codec.FrameDecoder())
        try:
            reply = await self._request(codec.InfoRequest(), timeout_s=timeout_s)
        except BaseException:
            await self.close()
            raise
        if not isinstance(reply, InfoReply):
            await self.close()
            raise ProtocolError(
                f"INFO answered with {type(reply).__name__}",
                device=self.name,
                hint="the peer is not a light-field generator app",
            )
        self._info = LfgInfo(
            display=(int(reply.display[0]), int(reply.display[1])),
            lens_grid=(int(reply.lens_grid[0]), int(reply.lens_grid[1])),
            lens_pitch_px=float(reply.lens_pitch_px),
            f_ml_mm=float(reply.f_ml_mm),
            model=reply.model,
        )
        if self.heartbeat_s > 0:
            self._heartbeat_task = asyncio.create_task(
                self._heartbeat_loop(), name=f"{self.name}-heartbeat"
            )
        log.info("%s: connected to %s:%d, %s", self.name, self.host, self.port, self._info)
        return self._info

    async def close(self) -> None:
        """Stop the heartbeat and reader, close the socket, fail waiting requests. Idempotent."""
        task, self._heartbeat_task = self._heartbeat_task, None
        if task is not None and task is not asyncio.current_task():
            task.cancel()
            # wait() neither raises the task's error nor swallows our own cancellation.
            await asyncio.wait([task])
        self._transport = None
        await self._link.close()

    async def stop(self, success: bool = True) -> None:
        """``success=False``: make safe, i.e. darken the display. Never raises."""
        if success:
            return
        try:
            await self.clear(timeout_s=min(self.timeout_s, 1.0))
        except Exception as exc:  # a safety call must not mask the original fault
            log.warning("%s: could not darken the display on stop: %s", self.name, exc)

    # -- commands ------------------------------------------------------------

    async def set_pixels(
        self,
        mask_or_coords: np.ndarray,
        value: int = 255,
        *,
        encoding: Encoding | None = None,
        timeout_s: float | None = None,
    ) -> int:
        """Light exactly these pixels at ``value`` (all others dark).

        Parameters
        ----------
        mask_or_coords : ndarray of bool, shape (V, U), or of int, shape (P, 2)
            A mask of the display, or ``[row, col]`` = ``[v, u]`` coordinates.
        value : int
            Grey level 0..255 of the lit pixels.
        encoding : Encoding, optional
            Force COORDS, BITMAP or RLE; by default the smallest is chosen.

        Returns
        -------
        int
            The display's frame counter after the change.
        """
        info = self._need_info()
        mask = self._as_mask(mask_or_coords, info.display)
        msg = codec.SetPixels(mask, int(value), encoding)
        return await self._command(msg, timeout_s, big=mask.size >= _THREAD_ENCODE_PIXELS)

    async def set_pattern(
        self,
        kind: Literal["gray", "binary"] = "gray",
        axis: Literal["u", "v"] = "u",
        bit: int = 0,
        inverted: bool = False,
        *,
        value: int = 255,
        timeout_s: float | None = None,
    ) -> int:
        """Show stripe pattern ``bit`` (0 = most significant) of the u or v code.

        The formula is ``drivers.lfg.patterns.stripe_pattern``; the app draws it,
        so only 5 bytes travel. Returns the display's frame counter.
        """
        info = self._need_info()
        if kind not in ("gray", "binary"):
            raise ValueError(f"pattern kind must be 'gray' or 'binary', got {kind!r}")
        if axis not in ("u", "v"):
            raise ValueError(f"pattern axis must be 'u' or 'v', got {axis!r}")
        limit = info.code_bits[axis]
        if not 0 <= int(bit) < limit:
            raise DeviceConfigError(
                f"pattern bit {bit} outside 0..{limit - 1} for axis {axis} "
                f"of the {info.display[0]}x{info.display[1]} display",
                device=self.name,
                hint="use bits 0..n_bits-1 (LfgInfo.code_bits)",
            )
        msg = codec.SetPattern(kind, axis, int(bit), bool(inverted), int(value))
        return await self._command(msg, timeout_s)

    async def set_image(self, image: np.ndarray, *, timeout_s: float | None = None) -> int:
        """Show a uint8 (V, U) grey-level image. Returns the display's frame counter."""
        info = self._need_info()
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.shape != info.display:
            raise ValueError(
                f"image must be uint8 of the display's shape {info.display}, "
                f"got {image.dtype} {image.shape}"
            )
        return await self._command(codec.SetImage(image), timeout_s, big=True)

    async def fill(self, value: int = 255, *, timeout_s: float | None = None) -> int:
        """Set every pixel to ``value``."""
        self._need_info()  # raises NotConnectedError before any I/O
        return await self._command(codec.Fill(int(value)), timeout_s)

    async def clear(self, *, timeout_s: float | None = None) -> int:
        """Darken the display."""
        return await self._command(codec.Clear(), timeout_s)

    async def heartbeat(self, *, timeout_s: float | None = None) -> int:
        """Probe the app once; returns the frame counter."""
        return await self._command(codec.Heartbeat(), timeout_s)

    # -- internals -------------------------------------------------------------

    def _as_mask(self, data: np.ndarray, display: tuple[int, int]) -> np.ndarray:
        arr = np.asarray(data)
        if arr.dtype == bool:
            if arr.shape != display:
                raise ValueError(
                    f"pixel mask must have the display's shape {display}, got {arr.shape}"
                )
            return arr
        if np.issubdtype(arr.dtype, np.integer) and arr.ndim == 2 and arr.shape[1] == 2:
            rows, cols = arr[:, 0].astype(np.int64), arr[:, 1].astype(np.int64)
            if arr.shape[0] and (
                rows.min() < 0
                or cols.min() < 0
                or rows.max() >= display[0]
                or cols.max() >= display[1]
            ):
                raise DeviceConfigError(
                    f"pixel coordinates outside the {display[0]}x{display[1]} display "
                    f"(rows {rows.min()}..{rows.max()}, cols {cols.min()}..{cols.max()})",
                    device=self.name,
                    hint="coordinates are 0-based [row, col] = [v, u]",
                )
            mask = np.zeros(display, dtype=bool)
            mask[rows, cols] = True
            return mask
        raise ValueError(
            f"set_pixels takes a bool (V, U) mask or int (P, 2) [row, col] coordinates, "
            f"got {arr.dtype} {arr.shape}"
        )

    async def _command(self, msg: Message, timeout_s: float | None, *, big: bool = False) -> int:
        reply = await self._request(msg, timeout_s=timeout_s, big=big)
        if not isinstance(reply, Ack):
            raise ProtocolError(
                f"{type(msg).__name__} answered with {type(reply).__name__}, expected ACK",
                device=self.name,
                hint="the app and the driver disagree on the protocol; update one of them",
            )
        self.display_seq = reply.display_seq
        return reply.display_seq

    async def _request(
        self, msg: Message, *, timeout_s: float | None = None, big: bool = False
    ) -> Message:
        self._link.check()
        timeout = self.timeout_s if timeout_s is None else float(timeout_s)
        rid = (next(self._ids) - 1) % 0xFFFFFFFF + 1  # 1..2**32-1; 0 is "no request"
        what = codec.message_type(msg).name
        if big:
            data = await asyncio.to_thread(codec.encode_message, msg, rid)
        else:
            data = codec.encode_message(msg, rid)
        bad_before = self.bad_frames_reported
        try:
            frame = await self._link.request(
                data, rid, what=f"{what} (request {rid})", timeout_s=timeout,
                hint="the display app is stalled or the link is down; check it, then reconnect",
            )
        except DeviceTimeoutError as exc:
            if self.bad_frames_reported > bad_before:
                raise DeviceTimeoutError(
                    f"{exc.message}; meanwhile the app "
                    f"reported a corrupted request: {self._bad_frame_text}",
                    device=self.name,
                    hint="the link corrupts data; check cable / WLAN, then retry",
                ) from exc
            raise
        reply = codec.decode_message(frame)  # ProtocolError for a garbled payload
        if isinstance(reply, Err):
            raise self._fault(what, reply)
        return reply

    def _fault(self, what: str, err: Err) -> DeviceFaultError:
        meaning, hint = codec.ERROR_CODES.get(
            err.code, (f"unknown error code {err.code}", "see the display app's log")
        )
        try:
            code_name = codec.ErrorCode(err.code).name
        except ValueError:
            code_name = "UNKNOWN"
        text = f"; the app says: {err.message}" if err.message else ""
        return DeviceFaultError(
            f"{what} refused with error {err.code} ({code_name}): {meaning}{text}",
            device=self.name,
            hint=hint,
            device_code=err.code,
        )

    def _notice(self, frame: codec.Frame) -> bool:
        """Take the app's notices of corrupted requests (ERR with request id 0)."""
        if frame.request_id != 0 or frame.type != codec.MsgType.ERR:
            return False
        # The app could not read one of our frames; that request gets no reply.
        with contextlib.suppress(ProtocolError):
            err = codec.decode_message(frame)
            self._bad_frame_text = getattr(err, "message", "")
        self.bad_frames_reported += 1
        log.warning("%s: the app received a corrupted frame: %s", self.name, self._bad_frame_text)
        return True

    async def _heartbeat_loop(self) -> None:
        while True:
            await asyncio.sleep(self.heartbeat_s)
            try:
                await self._request(codec.Heartbeat())
            except DeviceTimeoutError:
                await self._link.abort(
                    ConnectionLostError(
                        f"no heartbeat reply within {self.timeout_s} s",
                        device=self.name,
                        hint="the display app is stalled or gone; restart it, then reconnect",
                    )
                )
                return
            except (ConnectionLostError, NotConnectedError):
                return
            except (ProtocolError, DeviceFaultError) as exc:
                # A garbled or refused probe still proves the app is alive.
                log.debug("%s: heartbeat: %s", self.name, exc)

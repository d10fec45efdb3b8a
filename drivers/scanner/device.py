"""Laser deflection scanner: async device logic on top of the codec and a transport.

The device turns commands into frames, waits for their ACK (or ERROR) with an
explicit timeout through the link engine of :mod:`drivers.link` (one reader
task: ACKs meet their request by sequence number, the INFO reply its GET_INFO;
LINE, DONE and ERROR frames go to the scan's stream), and assembles a scan's
LINE frames into a deflection map ``(M, N, J, K)`` uint16 (thesis 4.4.1: one
J×K detector image per laser position). Its one rule: a map is returned only
when every line arrived exactly
once, and anything else — a missing line, a conflicting duplicate, a CRC error,
a stall longer than ``line_timeout_s``, a lost link, an ERROR frame — stops the
laser and raises. Duplicates with identical data are dropped: a retransmitted
line is harmless. The laser is also stopped on ``stop(success=False)``, which
never raises, so the station can always call it on the way out.

Protocol version 2 (negotiated from INFO: the host opens every session in
version 1, which every scanner speaks) lets a scan carry the PSD's mean
tangents in its LINE frames and switch the counts off; ``scan_lines`` returns
both, ``scan`` the counts as before.
"""

from __future__ import annotations

import asyncio
import contextlib
import inspect
import logging
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.errors import (
    AcquisitionError,
    DeviceConfigError,
    DeviceError,
    DeviceFaultError,
    DeviceTimeoutError,
    NotConnectedError,
    ProtocolError,
    StationError,
)
from drivers.link import LinkTrace, RequestLink
from drivers.scanner import codec
from drivers.scanner.transport import SerialTransport, Transport, UsbTransport

__all__ = ["ScanConfig", "ScanResult", "ScanStats", "ScannerDevice", "ScannerInfo"]

_log = logging.getLogger(__name__)

Progress = Callable[[int, int], Any]


@dataclass(frozen=True, slots=True)
class ScannerInfo:
    """What the scanner reported on connect (its INFO frame)."""

    angular: tuple[int, int]  # (J, K) detector bins
    max_lines: int
    max_points: int
    bit_depth: int
    max_angle_deg: float
    serial: str
    #: Protocol version of this session: min(driver, scanner).
    protocol: int = 1
    #: The scanner can carry its PSD's means in the LINE stream (``ScanConfig.psd_stream``).
    psd_stream: bool = False


@dataclass(frozen=True, slots=True)
class ScanConfig:
    """One scan: ``lines`` M laser lines of ``points`` N positions each.

    ``psd`` triggers the PSD; ``psd_stream`` (protocol 2, a scanner whose INFO
    offers it) puts the PSD's two mean tangents per point into every LINE;
    ``counts=False`` (protocol 2) leaves the detector counts out of the lines.
    """

    lines: int
    points: int
    exposure_us: float = 10.0
    psd: bool = False
    psd_stream: bool = False
    counts: bool = True


@dataclass(frozen=True, slots=True)
class ScanResult:
    """What a scan delivered: counts (M, N, J, K) uint16 and/or PSD means (M, N, 2) float32."""

    counts: np.ndarray | None
    psd: np.ndarray | None


class _Pipe:
    """The scanner's transport as the engine's pipe: reads wait for bytes, writes
    use the timeout of the request being sent; counts the bytes received."""

    def __init__(self, transport: Transport, stats: Callable[[], ScanStats]) -> None:
        self.transport = transport
        self._stats = stats
        self.write_timeout_s = 1.0

    @property
    def is_open(self) -> bool:
        return self.transport.is_open

    async def write(self, data: bytes) -> None:
        await self.transport.write(data, self.write_timeout_s)

    async def read(self) -> bytes:
        while not (data := await self.transport.read(1.0)):
            pass
        self._stats().bytes_received += len(data)
        return data

    async def close(self) -> None:
        await self.transport.close()


def _reply_key(frame: codec.Frame) -> Hashable | None:
    """What a frame answers: an ACK the request of its sequence number, INFO the GET_INFO."""
    m = frame.message
    if isinstance(m, codec.Ack):
        return ("ack", m.of_seq)
    return "info" if isinstance(m, codec.Info) else None


@dataclass(slots=True)
class ScanStats:
    """Counters from the last scan, for logs and benchmarks."""

    lines: int = 0
    duplicates_dropped: int = 0
    bytes_received: int = 0
    skipped_bytes: int = 0


class ScannerDevice:
    """Async driver for the laser deflection scanner.

    Parameters
    ----------
    transport : Transport
        The byte link (``SerialTransport`` or ``UsbTransport``).
    name : str
        Device name in errors and logs.
    line_timeout_s : float
        Longest wait for the next frame during a scan before it is declared stalled.
    trace : LinkTrace, optional
        Hooks on every request and frame (none by default).
    """

    def __init__(
        self, transport: Transport, *, name: str = "scanner", line_timeout_s: float = 2.0,
        trace: LinkTrace | None = None,
    ) -> None:
        if line_timeout_s <= 0:
            raise ValueError(f"line_timeout_s must be > 0, got {line_timeout_s}")
        self.transport = transport
        self.name = name
        self.line_timeout_s = line_timeout_s
        self._info: ScannerInfo | None = None
        self.config: ScanConfig | None = None
        self.stats = ScanStats()
        self._decoder = codec.FrameDecoder()
        self._pipe = _Pipe(transport, lambda: self.stats)
        self._link: RequestLink[codec.Frame] = RequestLink(
            name, key=_reply_key, notice=self._notice, on_failure=self._stream_failed,
            trace=trace,
        )
        # Frames beside the replies, in arrival order: LINE, DONE, ERROR, and every ACK
        # (a scan wakes on the STOP's ACK of an abort); a failure of the link as its error.
        self._stream: asyncio.Queue[codec.Frame | StationError] = asyncio.Queue()
        self._skip_errors = False
        self._in_flight = ""  # the request waiting for its reply, for ERROR messages
        self._seq = 0
        self._version = 1  # frames go out in version 1 until INFO says more is spoken
        self._lock = asyncio.Lock()
        self._scanning = False
        self._abort_requested = False

    @classmethod
    def from_url(
        cls,
        url: str,
        *,
        name: str = "scanner",
        line_timeout_s: float = 2.0,
        baudrate: int = 3_000_000,
        usb_backend: Any = None,
    ) -> ScannerDevice:
        """Build a device from a URL: ``usb://VID:PID``, a device path or a pyserial URL.

        ``usb_backend`` is a pyusb ``IBackend`` for ``usb://`` URLs (the simulator's,
        in tests); by default pyusb picks libusb.
        """
        transport: Transport
        if url.startswith("usb://"):
            transport = UsbTransport(url, backend=usb_backend, name=name)
        else:
            transport = SerialTransport(url, baudrate=baudrate, name=name)
        return cls(transport, name=name, line_timeout_s=line_timeout_s)

    # ------------------------------------------------------------------ plumbing

    def _err(self, cls: type[DeviceError], message: str, hint: str) -> DeviceError:
        return cls(message, device=self.name, hint=hint)

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFFFF
        return self._seq

    def _encode(self, msg: codec.Message, timeout_s: float) -> tuple[bytes, int]:
        if not self.transport.is_open:
            raise self._err(NotConnectedError, "not connected", "call connect() first")
        seq = self._next_seq()
        self._pipe.write_timeout_s = timeout_s
        return codec.encode(msg, seq, self._version), seq

    async def _send(self, msg: codec.Message, timeout_s: float) -> int:
        data, seq = self._encode(msg, timeout_s)
        await self._link.send(data)
        return seq

    def _notice(self, frame: codec.Frame) -> bool:
        """The reader's first look: LINE, DONE and ERROR go to the stream (an ERROR also
        fails the request in flight), ACKs to the stream and on to their request."""
        m = frame.message
        if isinstance(m, codec.Ack):
            self._stream.put_nowait(frame)
            return False
        if isinstance(m, codec.Error):
            if self._skip_errors:
                _log.debug("%s: ignoring %s left over from before the reconnect", self.name, m)
                return True
            self._link.fail_pending(self._fault(m, self._in_flight))
            self._stream.put_nowait(frame)
            return True
        if isinstance(m, codec.Line | codec.Done):
            self._stream.put_nowait(frame)
            return True
        return False

    def _stream_failed(self, exc: StationError) -> None:
        if not isinstance(exc, DeviceFaultError):  # an ERROR frame is in the stream already
            self._stream.put_nowait(exc)

    def _drop_stream(self, until: codec.Frame | None = None) -> None:
        """Forget the stream's frames (up to and including ``until``)."""
        while not self._stream.empty():
            if self._stream.get_nowait() is until is not None:
                return

    async def _next_frame(self, timeout_s: float, waiting_for: str) -> codec.Frame:
        """Next frame of the stream; ``DeviceTimeoutError`` on silence."""
        try:
            # Not asyncio.wait_for: on Python 3.11 it returns the item instead of raising
            # when the task is cancelled just as a frame arrives, so a scan cancelled
            # mid-stream (the PSD read failed beside it) carried on with the laser on to
            # its last line. asyncio.timeout delivers the cancellation.
            async with asyncio.timeout(timeout_s):
                item = await self._stream.get()
        except TimeoutError as exc:
            raise self._err(
                DeviceTimeoutError,
                f"no {waiting_for} within {timeout_s:g} s",
                "check the link and that the scanner is running; reconnect and retry",
            ) from exc
        if isinstance(item, StationError):
            raise item
        return item

    def _fault(self, err: codec.Error, during: str) -> DeviceFaultError:
        name = codec.ErrorCode.name_of(err.code)
        hint = codec.ERROR_HINTS.get(err.code, "see the scanner manual for this code; reconnect")
        return DeviceFaultError(
            f"scanner reported {name} during {during}: {err.message}", device=self.name,
            hint=hint, device_code=err.code,
        )

    async def _request(
        self, msg: codec.Message, timeout_s: float, reply: type, *, skip_errors: bool = False
    ) -> Any:
        """Send ``msg``; return the matching ``reply`` (an ``Ack`` for our seq, or ``Info``).

        ``skip_errors`` ignores ERROR frames (used for the STOP that opens a session,
        where an ERROR can only be left over from before the reconnect).
        """
        what = msg.type.name
        data, seq = self._encode(msg, timeout_s)
        self._drop_stream()  # what is still there is left over from an earlier exchange
        self._skip_errors, self._in_flight = skip_errors, what
        try:
            frame = await self._link.request(
                data, ("ack", seq) if reply is codec.Ack else "info",
                what=what, timeout_s=timeout_s, late=f"no reply to {what} within {timeout_s:g} s",
                hint="check the link and that the scanner is running; reconnect and retry",
            )
        finally:
            self._skip_errors = False
        self._drop_stream(until=frame)
        m = frame.message
        if isinstance(m, codec.Ack) and m.of_type != msg.type:
            raise self._err(
                ProtocolError,
                f"ACK for seq {seq} names type 0x{m.of_type:02X}, sent {what}",
                "driver and firmware disagree on the protocol; reconnect",
            )
        return m

    async def _reopen(self, timeout_s: float) -> None:
        await self._link.close()  # closes the transport
        self._drop_stream()
        self._decoder = codec.FrameDecoder()
        self._version = 1
        await self.transport.open(timeout_s)
        self._link.start(self._pipe, self._decoder)

    # ------------------------------------------------------------------ public API

    async def connect(self, timeout_s: float = 5.0) -> ScannerInfo:
        """Open the link (re-opening it after a fault), ask for INFO, make sure the laser is off."""
        async with self._lock:
            await self._reopen(timeout_s)
            try:
                await self._request(codec.Stop(), timeout_s, codec.Ack, skip_errors=True)
                info = await self._request(codec.GetInfo(), timeout_s, codec.Info)
            except DeviceTimeoutError as exc:
                await self._link.close()
                raise self._err(
                    NotConnectedError,
                    f"{self.transport.description} opened but the scanner did not answer "
                    f"within {timeout_s:g} s",
                    "check that the scanner is powered and the URL names it",
                ) from exc
            except BaseException:
                await self._link.close()
                raise
            protocol = min(codec.VERSION, info.protocol)
            self._version = protocol
            self._info = ScannerInfo(
                angular=(info.bins_j, info.bins_k),
                max_lines=info.max_lines,
                max_points=info.max_points,
                bit_depth=info.bit_depth,
                max_angle_deg=info.max_angle_deg,
                serial=info.serial,
                protocol=protocol,
                psd_stream=protocol >= 2 and info.psd_stream,
            )
            self.config = None
            return self._info

    async def configure(self, config: ScanConfig, timeout_s: float = 2.0) -> None:
        """Set lines, points, exposure and PSD trigger for the next scan."""
        info = self._need_info()
        for what, value, limit in (
            ("lines", config.lines, info.max_lines),
            ("points", config.points, info.max_points),
        ):
            if not 1 <= value <= limit:
                raise self._err(
                    DeviceConfigError,
                    f"{what}={value} outside 1..{limit}",
                    f"this scanner supports at most {limit} {what}",
                )
        if not config.exposure_us > 0:
            raise self._err(
                DeviceConfigError, f"exposure_us={config.exposure_us} must be > 0", "use e.g. 10.0"
            )
        if (config.psd_stream or not config.counts) and info.protocol < 2:
            raise self._err(
                DeviceConfigError,
                f"psd_stream / counts off need scanner protocol 2, {info.serial} speaks "
                f"{info.protocol}",
                "read the PSD over Modbus and keep the counts on with this scanner",
            )
        if config.psd_stream and not info.psd_stream:
            raise self._err(
                DeviceConfigError,
                f"scanner {info.serial} has no PSD on its DAQ (INFO offers no PSD stream)",
                "read the PSD over Modbus (psd_stream=False)",
            )
        if config.psd_stream and not config.psd:
            raise self._err(DeviceConfigError, "psd_stream needs psd=True (the PSD trigger)",
                            "set psd=True")
        payload = self._line_payload(config)
        if payload > self._decoder.max_payload:
            raise self._err(
                DeviceConfigError,
                f"a line of {config.points} points is {payload} bytes, over the driver's "
                f"{self._decoder.max_payload}-byte frame limit",
                "scan fewer points per line",
            )
        async with self._lock:
            await self._request(
                codec.Configure(config.lines, config.points, config.exposure_us, config.psd,
                                psd_stream=config.psd_stream, counts=config.counts),
                timeout_s,
                codec.Ack,
            )
            self.config = config

    def _line_payload(self, config: ScanConfig) -> int:
        info = self._need_info()
        counts = 2 * config.points * info.angular[0] * info.angular[1] if config.counts else 0
        if info.protocol < 2:
            return 4 + counts
        return 8 + counts + (8 * config.points if config.psd_stream else 0)

    async def scan(self, *, timeout_s: float, progress: Progress | None = None) -> np.ndarray:
        """Run the configured scan and return the deflection map (``scan_lines().counts``).

        Raises ``DeviceConfigError`` if the scan was configured with ``counts=False``;
        see :meth:`scan_lines` for the rest.
        """
        if self.config is not None and not self.config.counts:
            raise self._err(DeviceConfigError, "scan() of a scan configured without counts",
                            "call scan_lines() for the PSD means, or configure counts=True")
        result = await self.scan_lines(timeout_s=timeout_s, progress=progress)
        assert result.counts is not None
        return result.counts

    async def scan_lines(
        self, *, timeout_s: float, progress: Progress | None = None
    ) -> ScanResult:
        """Run the configured scan and return what its lines carried.

        Parameters
        ----------
        timeout_s : float
            Limit for the whole scan; each line must also arrive within ``line_timeout_s``.
        progress : callable, optional
            ``progress(lines_done, lines_total)`` after every new line; may be a
            coroutine function (it is awaited, so keep it quick).

        Returns
        -------
        ScanResult
            ``counts``: ndarray (M, N, J, K) uint16 (None when configured without
            counts); ``psd``: ndarray (M, N, 2) float32, x then y mean tangent
            (None unless ``psd_stream``). ``M = config.lines``, ``N = config.points``.

        Raises
        ------
        AcquisitionError
            Lines missing, conflicting duplicates, or the scan ended early.
        DeviceTimeoutError, ConnectionLostError, ProtocolError, DeviceFaultError
            The link stalled, dropped, corrupted a frame (a damaged or non-finite PSD
            field included), or the scanner reported a fault.
            In every case the laser has been told to stop and no map is returned.
        """
        info = self._need_info()
        config = self.config
        if config is None:
            raise self._err(NotConnectedError, "scan() before configure()", "call configure()")
        m_lines, n_points = config.lines, config.points
        j, k = info.angular
        line_bytes = 2 * n_points * j * k if config.counts else 0
        out = np.empty((m_lines, n_points, j, k) if config.counts else (m_lines, 0, 0, 0),
                       dtype=np.uint16)
        flat = out.reshape(m_lines, -1)
        psd = np.empty((m_lines, n_points, 2), np.float32) if config.psd_stream else None
        seen = np.zeros(m_lines, dtype=bool)
        stats = self.stats = ScanStats()
        skipped0 = self._decoder.skipped_bytes
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        async with self._lock:
            self._scanning, self._abort_requested = True, False
            try:
                await self._request(codec.Start(), min(timeout_s, self.line_timeout_s), codec.Ack)
                while True:
                    if self._abort_requested:
                        raise self._err(
                            AcquisitionError,
                            f"scan aborted by stop(success=False) after {stats.lines} of "
                            f"{m_lines} lines",
                            "the laser is off; rescan when ready",
                        )
                    left = deadline - loop.time()
                    if left <= 0:
                        raise self._err(
                            DeviceTimeoutError,
                            f"scan of {m_lines} lines not finished within {timeout_s:g} s "
                            f"({stats.lines} lines received)",
                            "raise timeout_s or scan fewer lines",
                        )
                    frame = await self._next_frame(
                        min(left, self.line_timeout_s), f"line {stats.lines} of {m_lines}"
                    )
                    msg = frame.message
                    if isinstance(msg, codec.Line):
                        new = self._store_line(msg, flat, seen, line_bytes, stats, psd)
                        if new and progress is not None:
                            result = progress(stats.lines, m_lines)
                            if inspect.isawaitable(result):
                                await result
                    elif isinstance(msg, codec.Done):
                        self._check_complete(seen, msg.lines)
                        break
                    elif isinstance(msg, codec.Error):
                        raise self._fault(msg, f"scan (after {stats.lines} of {m_lines} lines)")
                    else:
                        _log.debug("%s: ignoring %s during scan", self.name, msg)
            except BaseException:
                await self._make_safe()
                raise
            finally:
                self._scanning = False
                stats.skipped_bytes = self._decoder.skipped_bytes - skipped0
        return ScanResult(out if config.counts else None, psd)

    def _store_line(
        self,
        msg: codec.Line,
        flat: np.ndarray,
        seen: np.ndarray,
        line_bytes: int,
        stats: ScanStats,
        psd: np.ndarray | None = None,
    ) -> bool:
        """Store one line; True if it was new, False for an identical duplicate."""
        m_lines = flat.shape[0]
        if msg.index >= m_lines:
            raise self._err(
                AcquisitionError,
                f"line index {msg.index} outside the configured 0..{m_lines - 1}",
                "the scanner and the driver disagree on the configuration; reconnect and rescan",
            )
        if len(msg.data) != line_bytes:
            raise self._err(
                ProtocolError,
                f"line {msg.index} carries {len(msg.data)} bytes, expected {line_bytes}",
                "the scanner and the driver disagree on points or bins; reconnect and reconfigure",
            )
        values = msg.values()
        means = self._line_psd(msg, psd)
        if seen[msg.index]:
            same_psd = psd is None or psd[msg.index].tobytes() == means.tobytes()
            if not (np.array_equal(flat[msg.index], values) and same_psd):
                raise self._err(
                    AcquisitionError,
                    f"line {msg.index} arrived twice with different data",
                    "the link or the scanner is faulty; rescan",
                )
            stats.duplicates_dropped += 1
            return False
        flat[msg.index] = values
        if psd is not None:
            psd[msg.index] = means
        seen[msg.index] = True
        stats.lines += 1
        return True

    def _line_psd(self, msg: codec.Line, psd: np.ndarray | None) -> np.ndarray:
        """The line's PSD means (N, 2), checked: present iff streamed, N points, finite."""
        n_points = 0 if psd is None else psd.shape[1]
        got = len(msg.psd) // 8
        if got != n_points:
            raise self._err(
                ProtocolError,
                f"line {msg.index} carries a PSD field of {got} points, expected {n_points}",
                "the scanner and the driver disagree on the PSD stream; reconnect and rescan",
            )
        means = msg.psd_values()
        if n_points and not np.isfinite(means).all():
            bad = int(np.flatnonzero(~np.isfinite(means).all(axis=1))[0])
            raise self._err(
                ProtocolError,
                f"line {msg.index}: PSD mean at point {bad} is not a finite number "
                f"({means[bad].tolist()})",
                "the PSD or its DAQ input is faulty (saturated, unplugged); check it and rescan",
            )
        return means

    def _check_complete(self, seen: np.ndarray, reported: int) -> None:
        missing = np.flatnonzero(~seen)
        if missing.size:
            shown = ", ".join(str(i) for i in missing[:10]) + (" …" if missing.size > 10 else "")
            raise self._err(
                AcquisitionError,
                f"scan ended with {missing.size} of {seen.size} lines missing ({shown}); "
                f"scanner reports {reported} lines sent",
                "lines were lost on the link; rescan (check the cable if it repeats)",
            )
        if reported < seen.size:
            raise self._err(
                AcquisitionError,
                f"scanner reports only {reported} of {seen.size} lines sent",
                "rescan; the scanner aborted early",
            )

    @property
    def info(self) -> ScannerInfo | None:
        """What the scanner reported at ``connect``; ``None`` while the link is closed."""
        return self._info if self.transport.is_open else None

    @property
    def connected(self) -> bool:
        return self.info is not None

    def _need_info(self) -> ScannerInfo:
        info = self.info
        if info is None:
            raise self._err(NotConnectedError, "not connected", "call connect() first")
        return info

    async def _make_safe(self, *, reset: bool = True) -> None:
        """Best effort: tell the scanner to stop (laser off). Never raises."""
        if not self.transport.is_open:
            return
        try:
            await asyncio.shield(self._send(codec.Stop(), 0.5))
        except (Exception, asyncio.CancelledError) as exc:  # the link may be what failed
            _log.warning("%s: could not send STOP: %s", self.name, exc)
        if reset:
            # Frames of the aborted scan may still be in flight: start clean next time.
            self._drop_stream()

    async def stop(self, success: bool = True) -> None:
        """Stop any scan and turn the laser off. Never raises.

        ``success=False`` means "make yourself safe": the STOP frame is sent
        without waiting for anything else, even while a scan holds the device.
        """
        if not self.transport.is_open:
            return
        if not success:
            if self._scanning:
                # The running scan() sees the flag at its next frame (the STOP's
                # ACK at the latest), raises and cleans up.
                self._abort_requested = True
                await self._make_safe(reset=False)
            else:
                await self._make_safe()
            return
        try:
            async with self._lock:
                await self._request(codec.Stop(), 1.0, codec.Ack)
        except (DeviceError, OSError) as exc:
            _log.warning("%s: stop failed (%s); sending STOP without waiting", self.name, exc)
            await self._make_safe()

    async def close(self) -> None:
        """Turn the laser off (best effort) and close the link."""
        with contextlib.suppress(Exception):
            if self.transport.is_open:
                await self._make_safe()
        await self._link.close()
        await self.transport.close()  # also when the link was never started
        self._info = None
        self.config = None

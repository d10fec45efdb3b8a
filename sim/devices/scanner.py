"""Simulated laser deflection scanner speaking the driver's wire protocol.

The simulator serves one scanner over three real links: a pseudo-terminal
(``serve_pty()``: ``os.openpty``, the driver opens the slave path with
pyserial), a TCP socket (``serve_tcp()``: the driver uses pyserial's
``socket://`` URL) and USB (``usb_backend()``: a pyusb ``IBackend``, so the
driver's ``usb.core`` code runs unchanged). All three feed the same sans-IO
session logic, built on ``drivers.scanner.codec``.

Design choices:

* Counts are computed at acquisition, never stored in a render: on each START
  the simulator asks ``render_provider(lines, points)`` for the part's
  ``deflection_map`` (fractions of the beam power, 0..1) and adds shot noise,
  read noise, a slow laser-power drift and ADC quantisation from a generator
  seeded by ``(seed, scan_index)``. ``expected_counts`` recomputes exactly what
  scan ``scan_index`` sent, so tests can compare a driver's map bit for bit.
  Because scan ``i``'s noise depends only on ``(seed, i)``, the render and the
  settings, each START also starts drawing scan ``i + 1``'s noise in a thread
  (``draw_ahead``): a repeat scan of the same part then starts at once instead of
  after seconds of noise drawing, which is simulator cost, not device time.
* A scan is a generator of wire actions (bytes, stalls, disconnects) that the
  link pulls from, so a 25 MB map is never held as bytes, STOP takes effect
  between lines, and faults are inserted where a real link would make them.
* Faults are one-shot and keyed by line (``faults.add("drop", line=3)``);
  where they need random bytes they draw them from the simulator's seeded
  generator, so a faulty scan is reproducible. A fault fires once, so the
  next scan after a reconnect is clean: that is how recovery is tested.
* Protocol version 2 (``protocol=2``, the default): with a ``psd_source`` the
  scanner's DAQ samples a PSD, INFO offers the PSD stream, and a scan
  configured with ``psd_stream`` carries ``psd_source(render, configure)``
  — the very array the PSD simulator serves over Modbus — in its LINE frames.
  With the counts off no noise is drawn at START (the PSD path's START cost is
  then the render lookup and the PSD's own noise). Each host frame is answered
  in that frame's version; a scan's LINE and DONE frames use START's.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import threading
import time
import tty
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from drivers.errors import ProtocolError
from drivers.link import feed_all
from drivers.scanner import codec
from sim.devices._wire import Action, Disconnect, Stall

__all__ = [
    "FAULT_KINDS",
    "Fault",
    "ScanRecord",
    "ScannerFaults",
    "ScannerRender",
    "ScannerSimulator",
    "acquire_counts",
]

#: Faults a scan can suffer, each at a given line:
#: corrupt (a flipped payload byte: CRC error), garbage (noise bytes before the
#: frame: the driver must resynchronise and the scan still succeeds), drop (the
#: frame is lost), duplicate (sent twice, identical), conflict (sent again
#: later with different data), stall (``seconds`` of silence), disconnect (TCP
#: closed, USB unplugged, pty goes silent), error (an ERROR frame with ``code``;
#: the scanner aborts).
#: psd_corrupt (a flipped byte inside the LINE's PSD field: CRC error), psd_nan
#: (the PSD field holds a NaN mean and a valid CRC, as a saturated or unplugged
#: PSD input would give; the driver must reject it).
FAULT_KINDS = (
    "corrupt", "garbage", "drop", "duplicate", "conflict", "stall", "disconnect", "error",
    "psd_corrupt", "psd_nan",
)


class ScannerRender(Protocol):
    """What ``render_provider`` returns: ``deflection_map`` float32 (M, N, J, K) in 0..1."""

    deflection_map: np.ndarray


RenderProvider = Callable[[int, int], ScannerRender]
ScanStartCallback = Callable[[ScannerRender, codec.Configure], Any]
#: ``psd_source(render, configure)`` -> float32 (M, N, 2): the PSD means of this scan.
PsdSource = Callable[[ScannerRender, codec.Configure], np.ndarray]


@dataclass(frozen=True, slots=True)
class Fault:
    """One injected fault: ``kind`` (see ``FAULT_KINDS``) at scan line ``line``."""

    kind: str
    line: int
    seconds: float = 0.0
    code: int = codec.ErrorCode.LASER_FAULT


class ScannerFaults:
    """The simulator's fault hook: one-shot faults keyed by line, consumed when they fire."""

    def __init__(self) -> None:
        self._faults: list[Fault] = []
        self._lock = threading.Lock()
        self.fired: deque[Fault] = deque(maxlen=1000)  # the latest fired faults (bounded)

    def add(
        self,
        kind: str,
        *,
        line: int,
        seconds: float = 0.0,
        code: int = codec.ErrorCode.LASER_FAULT,
    ) -> Fault:
        """Arm ``kind`` for ``line`` of the next scan that reaches it."""
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown scanner fault {kind!r}; known: {', '.join(FAULT_KINDS)}")
        if line < 0:
            raise ValueError(f"fault line must be >= 0, got {line}")
        if kind == "stall" and not seconds > 0:
            raise ValueError(f"a stall needs seconds > 0, got {seconds}")
        fault = Fault(kind, line, seconds, code)
        with self._lock:
            self._faults.append(fault)
        return fault

    def add_random(
        self, kind: str, *, rate: float, lines: int, rng: np.random.Generator
    ) -> list[int]:
        """Arm ``kind`` on each of ``lines`` lines with probability ``rate``; return the lines."""
        if not 0.0 <= rate <= 1.0:
            raise ValueError(f"rate must be in 0..1, got {rate}")
        chosen = np.flatnonzero(rng.random(lines) < rate).tolist()
        for line in chosen:
            self.add(kind, line=line)
        return chosen

    def clear(self) -> None:
        with self._lock:
            self._faults.clear()

    @property
    def pending(self) -> list[Fault]:
        with self._lock:
            return list(self._faults)

    def take(self, line: int) -> list[Fault]:
        """Remove and return the faults armed for ``line``."""
        with self._lock:
            hit = [f for f in self._faults if f.line == line]
            self._faults = [f for f in self._faults if f.line != line]
            self.fired.extend(hit)
            return hit


#: Lines per step of a cancellable noise draw (a headlamp map: 16 steps of ~6 M values).
_DRAW_STEP_LINES = 64


def acquire_counts(
    deflection_map: np.ndarray,
    rng: np.random.Generator,
    *,
    bit_depth: int = 12,
    exposure_us: float = 10.0,
    reference_exposure_us: float = 10.0,
    full_well_e: float = 20_000.0,
    read_noise_counts: float = 1.5,
    laser_drift: float = 0.01,
    laser_power: float = 1.0,
) -> np.ndarray:
    """Detector counts for one scan of a noise-free deflection map.

    Parameters
    ----------
    deflection_map : ndarray of shape (M, N, J, K)
        Fraction of the beam power per detector bin, 0..1.
    rng : numpy.random.Generator
        Source of all noise; the draws are made in a fixed order.
    bit_depth : int
        ADC bits; counts are clipped to ``0 .. 2**bit_depth - 1``.
    exposure_us, reference_exposure_us : float
        A full-power beam fills ``full_well_e`` electrons at the reference exposure.
    full_well_e : float
        Electrons at full scale (sets the shot-noise level).
    read_noise_counts : float
        Gaussian read noise, in counts.
    laser_drift : float
        Relative amplitude of a slow sinusoidal laser-power drift over the lines.
    laser_power : float
        The laser's power relative to the nominal (an ageing laser: < 1), in (0, 10].

    Returns
    -------
    ndarray of shape (M, N, J, K), uint16
    """
    counts = _acquire_counts(deflection_map, rng, None, bit_depth=bit_depth,
                             exposure_us=exposure_us,
                             reference_exposure_us=reference_exposure_us,
                             full_well_e=full_well_e, read_noise_counts=read_noise_counts,
                             laser_drift=laser_drift, laser_power=laser_power)
    assert counts is not None  # only a cancelled draw returns None
    return counts


def _acquire_counts(
    deflection_map: np.ndarray,
    rng: np.random.Generator,
    cancelled: Callable[[], bool] | None,
    *,
    bit_depth: int,
    exposure_us: float,
    reference_exposure_us: float,
    full_well_e: float,
    read_noise_counts: float,
    laser_drift: float,
    laser_power: float = 1.0,
) -> np.ndarray | None:
    """:func:`acquire_counts`; with ``cancelled``, drawn in steps of lines and ``None`` as
    soon as ``cancelled()`` holds (the same numbers when it never does)."""
    a = np.asarray(deflection_map)
    if a.ndim != 4:
        raise ValueError(f"deflection_map must have shape (M, N, J, K), got {a.shape}")
    if not 1 <= bit_depth <= 16:
        raise ValueError(f"bit_depth must be in 1..16, got {bit_depth}")
    m_lines = a.shape[0]
    full_scale = (1 << bit_depth) - 1
    phase = rng.uniform(0.0, 2.0 * np.pi)
    gain = 1.0 + laser_drift * np.sin(2.0 * np.pi * np.arange(m_lines) / max(m_lines, 1) + phase)
    if not 0.0 < laser_power <= 10.0:
        raise ValueError(f"laser_power must be in (0, 10], got {laser_power}")
    if laser_power != 1.0:  # the nominal laser draws bit for bit as before
        gain *= laser_power
    # One float64 work buffer, updated in place (a headlamp-size map is 12.6 M values:
    # every temporary is 100 MB of fresh pages). The operations, their order and the
    # generator's draws are those of the plain expression
    #   clip(rint(poisson(clip(a, 0) * gain * s) * fs / well + normal(0, σ)), 0, fs)
    # so the counts are bit for bit the same (tests/sim/test_scanner_sim.py keeps it).
    work = np.maximum(a, 0.0, dtype=np.float64)
    work *= gain[:, None, None, None]
    work *= full_well_e * exposure_us / reference_exposure_us
    # The draws go in steps of ``step`` lines (all at once unless a caller may cancel):
    # the generator fills arrays element by element in C order, so steps over the first
    # axis, all Poisson steps before all normal ones, draw exactly the same numbers.
    step = m_lines if cancelled is None else max(1, min(m_lines, _DRAW_STEP_LINES))
    for lo in range(0, m_lines, step):
        if cancelled is not None and cancelled():
            return None
        part = work[lo : lo + step]
        electrons = rng.poisson(part)
        np.multiply(electrons, full_scale / full_well_e, out=part)
        del electrons
    for lo in range(0, m_lines, step):
        if cancelled is not None and cancelled():
            return None
        part = work[lo : lo + step]
        part += rng.normal(0.0, read_noise_counts, size=part.shape)
    np.rint(work, out=work)
    np.maximum(work, 0, out=work)
    np.minimum(work, full_scale, out=work)
    return work.astype(np.uint16)


@dataclass(slots=True)
class ScanRecord:
    """What one scan sent: its index, configuration and exact counts (M, N, J, K)."""

    index: int
    config: codec.Configure
    counts: np.ndarray
    completed: bool = False
    #: PSD means (M, N, 2) float32 the LINE frames carried (``psd_stream`` scans only).
    psd: np.ndarray | None = None
    #: ``time.perf_counter()`` when the first LINE frame was handed to the link
    #: (benchmarks time the link and the driver from here).
    stream_started: float | None = None


class _DrawAhead:
    """The noise of scan ``index``, drawn by :func:`acquire_counts` in a daemon thread.

    The simulator's START cost is its noise (seconds for 12.6 M counts on a busy
    machine), which a real scanner does not have: drawing it ahead, while the host
    reads and processes the scan before, keeps it off the next trigger → stored path.
    numpy's generator and ufunc loops release the GIL, so the thread does not stall an
    event loop in the same process.
    """

    def __init__(self, index: int, seed: int, deflection_map: np.ndarray,
                 noise: dict[str, Any]) -> None:
        self.index = index
        self.deflection_map = deflection_map
        self.noise = dict(noise)
        self._counts: np.ndarray | None = None
        self._seed = seed
        self._cancel = threading.Event()
        self.thread = threading.Thread(target=self._draw, name=f"scanner-sim draw {index}",
                                       daemon=True)
        self.thread.start()

    def _draw(self) -> None:
        try:
            self._counts = _acquire_counts(self.deflection_map,
                                           np.random.default_rng([self._seed, self.index]),
                                           self._cancel.is_set, **_noise_kw(self.noise))
        except Exception:  # the START that wanted it draws its own, and raises there
            self._counts = None

    def cancel(self) -> None:
        """Stop the draw at its next step of lines: no scan will use it (another part or
        setting, or a scan without counts took its index). The thread ends by itself."""
        self._cancel.set()

    def fits(self, index: int, deflection_map: np.ndarray, noise: dict[str, Any]) -> bool:
        """Drawn for this scan: its index, the very same map object and the same settings."""
        return (index == self.index and deflection_map is self.deflection_map
                and noise == self.noise)

    def result(self) -> np.ndarray | None:
        self.thread.join()
        return self._counts


def _noise_kw(noise: dict[str, Any]) -> dict[str, Any]:
    """``noise`` with :func:`acquire_counts`' defaults filled in (for ``_acquire_counts``)."""
    import inspect

    defaults = {k: p.default for k, p in inspect.signature(acquire_counts).parameters.items()
                if p.kind is inspect.Parameter.KEYWORD_ONLY}
    return {**defaults, **noise}


class _Session:
    """Protocol logic for one host connection (sans-IO): bytes in, actions out."""

    def __init__(self, sim: ScannerSimulator, link: str) -> None:
        self.sim = sim
        self.link = link
        self.decoder = codec.FrameDecoder()
        self.outbox: deque[bytes] = deque()
        self.scan: Iterator[Action] | None = None
        self.seq = 0
        self.closed = False
        self.version = 1  # of the last host frame: replies go out in it

    def _next_seq(self) -> int:
        self.seq = (self.seq + 1) & 0xFFFF
        return self.seq

    def _send(self, msg: codec.Message) -> None:
        self.outbox.append(codec.encode(msg, self._next_seq(), self.version))

    def _error(self, code: int, text: str) -> None:
        self._send(codec.Error(code, text))

    def receive(self, data: bytes) -> None:
        for item in feed_all(self.decoder, data):
            if isinstance(item, ProtocolError):  # the firmware answers a bad frame with BAD_FRAME
                self._error(codec.ErrorCode.BAD_FRAME, item.message[:200])
            else:
                self._handle(item)

    def _handle(self, frame: codec.Frame) -> None:
        sim, msg = self.sim, frame.message
        ack = codec.Ack(msg.type, frame.seq)
        if frame.version > sim.protocol:
            self.version = sim.protocol
            self._error(codec.ErrorCode.BAD_FRAME,
                        f"frame version {frame.version}; this scanner speaks {sim.protocol}")
            return
        self.version = frame.version
        if isinstance(msg, codec.Stop):
            self.abort("STOP")
            self._send(ack)
        elif isinstance(msg, codec.GetInfo):
            self._send(sim.info)
        elif isinstance(msg, codec.Configure):
            if self.scan is not None:
                self._error(codec.ErrorCode.BUSY, "CONFIGURE while scanning")
            elif not (1 <= msg.lines <= sim.max_lines and 1 <= msg.points <= sim.max_points):
                self._error(
                    codec.ErrorCode.CONFIG_RANGE,
                    f"{msg.lines}x{msg.points} exceeds {sim.max_lines}x{sim.max_points}",
                )
            elif not msg.exposure_us > 0:
                self._error(codec.ErrorCode.CONFIG_RANGE, f"exposure {msg.exposure_us} us")
            elif msg.psd_stream and sim.psd_source is None:
                self._error(codec.ErrorCode.CONFIG_RANGE, "no PSD on the DAQ input")
            else:
                sim.config = msg
                self._send(ack)
        elif isinstance(msg, codec.Start):
            if self.scan is not None:
                self._error(codec.ErrorCode.BUSY, "START while scanning")
            elif sim.config is None:
                self._error(codec.ErrorCode.NOT_CONFIGURED, "START before CONFIGURE")
            else:
                try:
                    record = sim._begin_scan(sim.config, self.link)
                except Exception as exc:  # a bad render provider is a device fault
                    self._error(codec.ErrorCode.INTERNAL, f"render failed: {exc}"[:200])
                    return
                self._send(ack)
                self.scan = self._scan_actions(record, self.version)
        else:
            self._error(codec.ErrorCode.BAD_COMMAND, f"unexpected {msg.type.name} from host")

    def abort(self, reason: str) -> None:
        if self.scan is not None:
            self.scan = None
            self.sim._laser(False, reason)

    def _scan_actions(self, record: ScanRecord, version: int = 1) -> Iterator[Action]:
        sim = self.sim
        counts, psd = record.counts, record.psd
        m_lines = counts.shape[0]
        conflicts: list[int] = []
        record.stream_started = time.perf_counter()

        def line(m: int, values: np.ndarray, means: np.ndarray | None = None) -> bytes:
            if psd is not None and means is None:
                means = psd[m]
            return codec.encode_line(m, values, self._next_seq(), psd=means, version=version)

        for m in range(m_lines):
            frame = line(m, counts[m])
            send = [frame]
            for fault in sim.faults.take(m):
                kind = fault.kind
                if kind in ("psd_corrupt", "psd_nan") and psd is None:
                    continue  # no PSD field in this scan's lines
                if kind == "psd_corrupt":
                    bad = bytearray(frame)
                    field = psd[m].nbytes
                    end = len(frame) - codec.TRAILER_SIZE
                    bad[end - field + int(sim.rng.integers(0, field))] ^= 0xFF
                    send = [bytes(bad)]
                elif kind == "psd_nan":
                    means = psd[m].copy()
                    means[int(sim.rng.integers(0, means.shape[0])), 0] = np.nan
                    send = [line(m, counts[m], means)]
                elif kind == "corrupt":
                    bad = bytearray(frame)
                    body = len(frame) - codec.HEADER_SIZE - 8
                    pos = codec.HEADER_SIZE + 4 + int(sim.rng.integers(0, body))
                    bad[pos] ^= 0xFF
                    send = [bytes(bad)]
                elif kind == "garbage":
                    size = int(sim.rng.integers(1, 64))
                    noise = sim.rng.integers(0, 256, size=size, dtype=np.uint8)
                    # Include a false sync word so the header check is exercised too.
                    send.insert(0, noise.tobytes() + codec.SYNC + noise[:8].tobytes())
                elif kind == "drop":
                    send = []
                elif kind == "duplicate":
                    send.append(line(m, counts[m]))
                elif kind == "conflict":
                    conflicts.append(m)
                elif kind == "stall":
                    yield Stall(fault.seconds)
                elif kind == "disconnect":
                    self.abort("disconnect")
                    yield Disconnect()
                    return
                elif kind == "error":
                    error = codec.Error(fault.code, f"fault injected at line {m}")
                    yield codec.encode(error, self._next_seq())
                    self.abort(codec.ErrorCode.name_of(fault.code))
                    return
            yield from send
            if self.scan is None:  # STOP arrived while this line was on the wire
                return
        for m in conflicts:
            other = counts[m].copy()
            if other.size:
                other.flat[0] ^= 1
                yield line(m, other)
            else:
                means = psd[m].copy()
                means[0, 0] += 1.0
                yield line(m, other, means)
        record.completed = True
        sim._laser(False, "DONE")
        self.scan = None
        yield codec.encode(codec.Done(m_lines), self._next_seq(), version)

    def next_action(self) -> Action | None:
        """The next thing to put on the wire, or None when idle."""
        if self.outbox:
            return self.outbox.popleft()
        if self.scan is not None:
            scan = self.scan
            action = next(scan, None)
            if action is None and self.scan is scan:
                self.scan = None
                return self.outbox.popleft() if self.outbox else None
            return action
        return None

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.abort("host disconnected")


class ScannerSimulator:
    """A laser deflection scanner on 127.0.0.1, a pty and a pyusb backend.

    Parameters
    ----------
    render_provider : callable
        ``render_provider(lines, points)`` -> object with ``deflection_map``
        float32 (lines, points, J, K) in 0..1; called on every START.
    seed : int
        Seed for the noise of every scan and for the faults' random bytes.
    bit_depth : int
        ADC bits of the detector array.
    angular : (int, int)
        Detector bins (J, K) reported in INFO.
    max_lines, max_points : int
        Limits reported in INFO.
    max_angle_deg : float
        Half-range of the detector bins (uniform in tan α).
    serial : str
        Serial number reported in INFO and in the USB string descriptor.
    noise : dict, optional
        Keyword arguments for ``acquire_counts`` (``full_well_e``,
        ``read_noise_counts``, ``laser_drift``, ``reference_exposure_us``).
    keep_scans : int
        How many recent :class:`ScanRecord` (each with its counts) ``scans`` keeps; older
        ones are dropped so a long-running simulator does not grow by one acquisition per
        job. ``scan_count`` counts all scans.
    draw_ahead : bool
        After each START, draw the *next* scan's noise in a background thread (for the
        same render and settings), so the next START does not wait for it. The counts
        are the same either way (the noise of scan ``i`` depends only on ``(seed, i)``);
        a draw that does not fit the next START (another part, other settings) is
        discarded and that scan draws its own.
    """

    def __init__(
        self,
        render_provider: RenderProvider,
        *,
        seed: int,
        bit_depth: int = 12,
        angular: tuple[int, int] = (3, 3),
        max_lines: int = 4096,
        max_points: int = 4096,
        max_angle_deg: float = 2.0,
        serial: str = "LDS-SIM-0001",
        noise: dict[str, float] | None = None,
        protocol: int = codec.VERSION,
        psd_source: PsdSource | None = None,
        keep_scans: int = 4,
        draw_ahead: bool = True,
    ) -> None:
        if not 1 <= bit_depth <= 16:
            raise ValueError(f"bit_depth must be in 1..16, got {bit_depth}")
        if keep_scans < 1:
            raise ValueError(f"keep_scans must be >= 1, got {keep_scans}")
        self.render_provider = render_provider
        self.seed = int(seed)
        self.bit_depth = bit_depth
        self.angular = (int(angular[0]), int(angular[1]))
        self.max_lines = max_lines
        self.max_points = max_points
        self.noise = dict(noise or {})
        if protocol not in codec.VERSIONS:
            raise ValueError(f"protocol must be one of {codec.VERSIONS}, got {protocol}")
        self.protocol = protocol
        self._psd_source = psd_source
        self.info = codec.Info(
            self.angular[0], self.angular[1], bit_depth, max_points, max_lines,
            float(max_angle_deg), serial, protocol=protocol,
            psd_stream=protocol >= 2 and psd_source is not None,
        )
        self.serial = serial
        self.faults = ScannerFaults()
        self.rng = np.random.default_rng([self.seed, 0xFA17])
        self.config: codec.Configure | None = None
        #: The most recent scans (bounded: a daemon runs thousands of jobs, and each record
        #: holds one acquisition's counts). ``scan_count`` counts every scan ever begun and
        #: seeds the next scan's noise.
        self.scans: deque[ScanRecord] = deque(maxlen=keep_scans)
        self.scan_count = 0
        self.laser_on = False
        self.laser_events: deque[tuple[bool, str]] = deque(maxlen=1000)
        self._scan_start_callbacks: list[ScanStartCallback] = []
        self._lock = threading.Lock()
        self._tasks: set[asyncio.Task] = set()
        self._servers: list[asyncio.AbstractServer] = []
        self._fds: list[int] = []
        self._usb: Any = None
        self.draw_ahead = draw_ahead
        self._ahead: _DrawAhead | None = None
        #: Scans whose counts came from a draw made ahead / drawn at their own START.
        self.draws_ahead_used = 0
        self.draws_at_start = 0

    def set_optics(self, *, angular: tuple[int, int], max_angle_deg: float) -> None:
        """Change the detector bins and range (what INFO reports from the next connect)."""
        j, k = int(angular[0]), int(angular[1])
        if not (1 <= j <= 255 and 1 <= k <= 255):
            raise ValueError(f"angular bins must be in 1..255, got {angular}")
        if not 0 < max_angle_deg < 90:
            raise ValueError(f"max_angle_deg must be in (0, 90), got {max_angle_deg}")
        self.angular = (j, k)
        info = self.info
        self.info = codec.Info(
            j, k, info.bit_depth, info.max_points, info.max_lines, float(max_angle_deg),
            info.serial, protocol=info.protocol, psd_stream=info.psd_stream,
        )

    @property
    def psd_source(self) -> PsdSource | None:
        """Where the DAQ's PSD channel reads from (None: no PSD on the DAQ)."""
        return self._psd_source

    @psd_source.setter
    def psd_source(self, source: PsdSource | None) -> None:
        self._psd_source = source
        info = self.info
        self.info = codec.Info(
            info.bins_j, info.bins_k, info.bit_depth, info.max_points, info.max_lines,
            info.max_angle_deg, info.serial, protocol=info.protocol,
            psd_stream=info.protocol >= 2 and source is not None,
        )

    # ----------------------------------------------------------------- data

    def on_scan_start(self, callback: ScanStartCallback) -> None:
        """Call ``callback(render, configure)`` at every START (e.g. to load the PSD sim)."""
        self._scan_start_callbacks.append(callback)

    def _render(self, lines: int, points: int) -> ScannerRender:
        render = self.render_provider(lines, points)
        shape = np.shape(render.deflection_map)
        want = (lines, points, *self.angular)
        if shape != want:
            raise ValueError(f"render_provider gave a map of shape {shape}, expected {want}")
        return render

    def expected_counts(
        self, lines: int, points: int, *, scan_index: int = 0, exposure_us: float = 10.0
    ) -> np.ndarray:
        """The exact counts scan number ``scan_index`` sends for this provider and seed."""
        render = self._render(lines, points)
        return acquire_counts(
            render.deflection_map,
            np.random.default_rng([self.seed, scan_index]),
            bit_depth=self.bit_depth,
            exposure_us=exposure_us,
            **self.noise,
        )

    def _begin_scan(self, config: codec.Configure, link: str) -> ScanRecord:
        with self._lock:
            index = self.scan_count
            self.scan_count += 1
            render = self._render(config.lines, config.points)
            for callback in self._scan_start_callbacks:
                callback(render, config)
            if config.counts:
                noise = {"bit_depth": self.bit_depth, "exposure_us": config.exposure_us,
                         **self.noise}
                counts = self._take_ahead(index, render.deflection_map, noise)
                if counts is None:
                    counts = acquire_counts(render.deflection_map,
                                            np.random.default_rng([self.seed, index]), **noise)
                    self.draws_at_start += 1
                else:
                    self.draws_ahead_used += 1
                if self.draw_ahead:
                    self._ahead = _DrawAhead(index + 1, self.seed, render.deflection_map, noise)
            else:  # the detector array is not read out: no counts, no noise to draw
                counts = np.empty((config.lines, config.points, 0), np.uint16)
                ahead = self._ahead
                if ahead is not None and ahead.index <= index:
                    # The noise drawn ahead was for this scan's index, which a scan without
                    # counts now takes: stop it rather than let it compete with this scan.
                    ahead.cancel()
                    self._ahead = None
            psd = None
            if config.psd_stream:
                assert self._psd_source is not None  # CONFIGURE checked it
                psd = np.ascontiguousarray(self._psd_source(render, config), dtype=np.float32)
                if psd.shape != (config.lines, config.points, 2):
                    raise ValueError(f"psd_source gave means of shape {psd.shape}, expected "
                                     f"{(config.lines, config.points, 2)}")
            record = ScanRecord(index, config, counts, psd=psd)
            self.scans.append(record)
        self._laser(True, f"START via {link}")
        return record

    def _take_ahead(self, index: int, deflection_map: np.ndarray,
                    noise: dict[str, Any]) -> np.ndarray | None:
        """The counts drawn ahead for scan ``index``, if they fit (waits for the draw)."""
        ahead, self._ahead = self._ahead, None
        if ahead is None:
            return None
        if not ahead.fits(index, deflection_map, noise):
            ahead.cancel()  # drawn for another part or setting: stopped, unused
            return None
        return ahead.result()

    def _laser(self, on: bool, reason: str) -> None:
        with self._lock:
            if self.laser_on != on:
                self.laser_on = on
                self.laser_events.append((on, reason))

    # ----------------------------------------------------------------- async links

    def _spawn(self, coro: Any, name: str) -> asyncio.Task:
        task = asyncio.get_running_loop().create_task(coro, name=name)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    async def _pump(self, session: _Session, write: Callable, wake: asyncio.Event) -> None:
        """Move the session's actions onto the wire until it disconnects."""
        while not session.closed:
            action = session.next_action()
            if action is None:
                wake.clear()
                await wake.wait()
            elif isinstance(action, Stall):
                await asyncio.sleep(action.seconds)
            elif isinstance(action, Disconnect):
                return
            else:
                await write(action)

    async def serve_tcp(self) -> str:
        """Listen on 127.0.0.1 (port 0); return the driver's URL ``socket://127.0.0.1:PORT``."""

        async def handle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            session = _Session(self, "tcp")
            wake = asyncio.Event()

            async def write(data: bytes) -> None:
                writer.write(data)
                await writer.drain()

            async def read_loop() -> None:
                while not session.closed:
                    data = await reader.read(65536)
                    if not data:
                        return
                    session.receive(data)
                    wake.set()

            pump = asyncio.ensure_future(self._pump(session, write, wake))
            reading = asyncio.ensure_future(read_loop())
            try:
                await asyncio.wait({pump, reading}, return_when=asyncio.FIRST_COMPLETED)
            except asyncio.CancelledError:
                pass
            finally:
                session.close()
                for task in (pump, reading):
                    task.cancel()
                await asyncio.gather(pump, reading, return_exceptions=True)
                if pump.done() and not pump.cancelled() and pump.exception() is None:
                    # A disconnect fault: reset the connection like a pulled cable.
                    with contextlib.suppress(Exception):
                        writer.transport.abort()
                writer.close()
                with contextlib.suppress(Exception):
                    await writer.wait_closed()

        def handle_task(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            self._spawn(handle(reader, writer), "scanner-sim tcp session")

        server = await asyncio.start_server(handle_task, "127.0.0.1", 0)
        self._servers.append(server)
        port = server.sockets[0].getsockname()[1]
        return f"socket://127.0.0.1:{port}"

    async def serve_pty(self) -> str:
        """Open a pseudo-terminal and serve on its master; return the slave's path.

        The simulator keeps its own handle on the slave so the master never sees
        a hang-up when the driver closes and reopens the port. A disconnect
        fault makes the link go silent (a serial line cannot be "closed").
        """
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._fds += [master, slave]
        path = os.ttyname(slave)
        session = _Session(self, "pty")
        wake = asyncio.Event()
        loop = asyncio.get_running_loop()

        async def wait_fd(add: Callable, remove: Callable) -> None:
            fut = loop.create_future()
            add(master, lambda: fut.done() or fut.set_result(None))
            try:
                await fut
            finally:
                remove(master)

        async def write(data: bytes) -> None:
            view = memoryview(data)
            while view:
                try:
                    n = os.write(master, view)
                    view = view[n:]
                except BlockingIOError:
                    await wait_fd(loop.add_writer, loop.remove_writer)

        async def run() -> None:
            nonlocal session
            while True:
                pump = asyncio.ensure_future(self._pump(session, write, wake))
                try:
                    while not pump.done():
                        try:
                            data = os.read(master, 65536)
                        except BlockingIOError:
                            reader = asyncio.ensure_future(
                                wait_fd(loop.add_reader, loop.remove_reader)
                            )
                            try:
                                await asyncio.wait(
                                    {reader, pump}, return_when=asyncio.FIRST_COMPLETED
                                )
                            finally:
                                reader.cancel()
                                await asyncio.gather(reader, return_exceptions=True)
                            continue
                        session.receive(data)
                        wake.set()
                finally:
                    pump.cancel()
                    await asyncio.gather(pump, return_exceptions=True)
                # Disconnect fault: go silent, forget the session, and start afresh.
                session.close()
                session = _Session(self, "pty")

        self._spawn(run(), "scanner-sim pty")
        return path

    def usb_backend(self, *, vendor_id: int = 0x1209, product_id: int = 0x4C44) -> Any:
        """A pyusb ``IBackend`` with this scanner as its only device (``usb://1209:4c44``)."""
        from sim.devices._usb_backend import SimUsbBackend

        if self._usb is None:
            self._usb = SimUsbBackend(self, vendor_id=vendor_id, product_id=product_id)
        return self._usb

    def _session_factory(self, link: str) -> _Session:
        return _Session(self, link)

    async def close(self) -> None:
        """Stop serving: close servers and sessions, cancel tasks, close fds."""
        for server in self._servers:
            server.close()
        tasks = list(self._tasks)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        for server in self._servers:
            with contextlib.suppress(Exception):
                await server.wait_closed()
        self._servers.clear()
        for fd in self._fds:
            with contextlib.suppress(OSError):
                os.close(fd)
        self._fds.clear()
        if self._usb is not None:
            self._usb.unplug()
        ahead, self._ahead = self._ahead, None
        if ahead is not None:
            ahead.cancel()
            await asyncio.to_thread(ahead.thread.join, 30.0)
        self._laser(False, "simulator closed")

    async def __aenter__(self) -> ScannerSimulator:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

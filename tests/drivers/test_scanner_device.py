"""ScannerDevice against the simulator over a pty, a TCP socket and the pyusb backend.

Every test runs the real driver code (codec, pyserial or pyusb transport,
assembly) against the real simulator; faults are injected on the simulator's
side and must come out as the driver's own errors, with the laser off and no
map returned, and a reconnect must give a clean scan.
"""

from __future__ import annotations

import asyncio
import dataclasses
import os
import socket
import threading
from types import SimpleNamespace

import numpy as np
import pytest

from drivers import errors
from drivers.scanner import ScanConfig, ScannerDevice
from sim.devices.scanner import ScannerSimulator

M, N = 6, 17


def synthetic_render(lines: int, points: int) -> SimpleNamespace:
    """A deterministic deflection map: a spot drifting over the 3×3 bins, 90 % of the power."""
    rng = np.random.default_rng(0)
    a = rng.random((lines, points, 3, 3)).astype(np.float32) ** 4
    a[:, :, 1, 1] += 2.0
    a *= 0.9 / a.sum(axis=(2, 3), keepdims=True)
    return SimpleNamespace(deflection_map=a)


@pytest.fixture
async def sim():
    s = ScannerSimulator(synthetic_render, seed=7)
    try:
        yield s
    finally:
        await s.close()


async def make_device(sim: ScannerSimulator, link: str, **kw) -> ScannerDevice:
    if link == "tcp":
        return ScannerDevice.from_url(await sim.serve_tcp(), **kw)
    if link == "pty":
        return ScannerDevice.from_url(await sim.serve_pty(), **kw)
    return ScannerDevice.from_url("usb://1209:4c44", usb_backend=sim.usb_backend(), **kw)


LINKS = ["pty", "tcp", "usb"]



@pytest.mark.parametrize("link", LINKS)
async def test_scan_reproduces_render_plus_seeded_noise(sim, link):
    dev = await make_device(sim, link)
    try:
        info = await dev.connect(timeout_s=2.0)
        assert info.angular == (3, 3) and info.bit_depth == 12 and info.serial == "LDS-SIM-0001"
        await dev.configure(ScanConfig(lines=M, points=N, exposure_us=10.0))
        calls = []
        a = await dev.scan(timeout_s=10.0, progress=lambda done, total: calls.append((done, total)))
    finally:
        await dev.close()
    expected = sim.expected_counts(M, N, scan_index=0)
    assert a.dtype == np.uint16 and a.shape == (M, N, 3, 3)
    np.testing.assert_array_equal(a, expected)
    assert calls == [(i, M) for i in range(1, M + 1)]
    # The noise is real: counts differ from the noise-free scaling, but not by much.
    clean = synthetic_render(M, N).deflection_map * 4095
    assert not np.array_equal(a, np.rint(clean).astype(np.uint16))
    assert np.abs(a - clean).mean() < 0.05 * 4095
    assert [on for on, _ in sim.laser_events] == [True, False]
    assert sim.laser_events[-1][1] == "DONE" and not sim.laser_on


async def test_a_second_scan_gets_fresh_noise(sim):
    dev = await make_device(sim, "tcp")
    try:
        await dev.connect(2.0)
        await dev.configure(ScanConfig(M, N))
        first = await dev.scan(timeout_s=5.0)
        second = await dev.scan(timeout_s=5.0)
    finally:
        await dev.close()
    np.testing.assert_array_equal(second, sim.expected_counts(M, N, scan_index=1))
    assert not np.array_equal(first, second)


async def test_configure_validates_against_info(sim):
    dev = await make_device(sim, "tcp")
    try:
        await dev.connect(2.0)
        with pytest.raises(errors.DeviceConfigError, match=r"lines=5000 outside 1\.\.4096"):
            await dev.configure(ScanConfig(5000, 10))
        with pytest.raises(errors.DeviceConfigError, match="exposure_us"):
            await dev.configure(ScanConfig(10, 10, exposure_us=0.0))
        # Pretend the driver believed a larger limit: the scanner itself refuses.
        dev._info = dataclasses.replace(dev.info, max_lines=100_000)
        with pytest.raises(errors.DeviceFaultError, match="CONFIG_RANGE") as err:
            await dev.configure(ScanConfig(5000, 10))
        assert err.value.device == "scanner" and "at most" in err.value.hint
    finally:
        await dev.close()


async def test_scan_before_configure_and_unreachable_device(sim):
    dev = await make_device(sim, "tcp")
    with pytest.raises(errors.NotConnectedError, match="connect"):
        await dev.configure(ScanConfig(2, 2))
    await dev.connect(2.0)
    with pytest.raises(errors.NotConnectedError, match="configure"):
        await dev.scan(timeout_s=1.0)
    await dev.close()

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    nobody = ScannerDevice.from_url(f"socket://127.0.0.1:{port}")
    with pytest.raises(errors.NotConnectedError, match="cannot open"):
        await nobody.connect(1.0)
    with pytest.raises(errors.NotConnectedError, match="no USB device 1209:9999"):
        await ScannerDevice.from_url(
            "usb://1209:9999", usb_backend=sim.usb_backend()
        ).connect(1.0)
    with pytest.raises(errors.DeviceConfigError, match="VID:PID"):
        ScannerDevice.from_url("usb://bogus")


async def _faulty_scan(sim, dev, kind, **fault):
    await dev.connect(2.0)
    await dev.configure(ScanConfig(M, N))
    sim.faults.add(kind, line=3, **fault)
    return await dev.scan(timeout_s=10.0)


async def _clean_rescan(sim, dev):
    """After a fault: reconnect, rescan, and get exactly that scan's counts."""
    await dev.connect(2.0)
    await dev.configure(ScanConfig(M, N))
    a = await dev.scan(timeout_s=10.0)
    np.testing.assert_array_equal(a, sim.expected_counts(M, N, scan_index=sim.scan_count - 1))


FAILING_FAULTS = [
    ("corrupt", {}, errors.ProtocolError, "CRC mismatch in LINE"),
    ("drop", {}, errors.AcquisitionError, r"1 of 6 lines missing \(3\)"),
    ("conflict", {}, errors.AcquisitionError, "line 3 arrived twice with different data"),
    ("error", {}, errors.DeviceFaultError, "LASER_FAULT during scan"),
    ("stall", {"seconds": 1.0}, errors.DeviceTimeoutError, "no line 3 of 6 within 0.5 s"),
]


@pytest.mark.parametrize("link", ["tcp", "usb"])
@pytest.mark.parametrize(("kind", "fault", "exc", "match"), FAILING_FAULTS)
async def test_fault_gives_clear_error_laser_off_and_recovery(
    sim, link, kind, fault, exc, match, eventually
):
    dev = await make_device(sim, link, line_timeout_s=0.5)
    try:
        with pytest.raises(exc, match=match) as err:
            await _faulty_scan(sim, dev, kind, **fault)
        assert err.value.device == "scanner" and err.value.hint
        assert await eventually(lambda: not sim.laser_on)  # the STOP frame got there
        if kind == "error":
            assert not sim.scans[0].completed  # the scanner itself aborted
        await asyncio.sleep(fault.get("seconds", 0.0))  # let a stall run out
        await _clean_rescan(sim, dev)
    finally:
        await dev.close()


@pytest.mark.parametrize(
    ("link", "exc", "match"),
    [
        ("tcp", errors.ConnectionLostError, "socket disconnected"),
        ("usb", errors.ConnectionLostError, "No such device"),
        ("pty", errors.DeviceTimeoutError, "no line 3 of 6"),  # a serial line just goes quiet
    ],
)
async def test_disconnect_mid_scan_then_reconnect(sim, link, exc, match, eventually):
    dev = await make_device(sim, link, line_timeout_s=0.5)
    try:
        with pytest.raises(exc, match=match):
            await _faulty_scan(sim, dev, "disconnect")
        assert await eventually(lambda: not sim.laser_on)
        assert sim.laser_events[-1] == (False, "disconnect")
        await _clean_rescan(sim, dev)
    finally:
        await dev.close()


@pytest.mark.parametrize("link", LINKS)
async def test_harmless_faults_are_absorbed(sim, link):
    dev = await make_device(sim, link, line_timeout_s=1.0)
    try:
        await dev.connect(2.0)
        await dev.configure(ScanConfig(M, N))
        sim.faults.add("duplicate", line=1)
        sim.faults.add("garbage", line=2)
        sim.faults.add("stall", line=4, seconds=0.1)
        a = await dev.scan(timeout_s=10.0)
    finally:
        await dev.close()
    np.testing.assert_array_equal(a, sim.expected_counts(M, N, scan_index=0))
    assert dev.stats.duplicates_dropped == 1 and dev.stats.skipped_bytes > 0
    assert [f.kind for f in sim.faults.fired] == ["duplicate", "garbage", "stall"]


@pytest.mark.parametrize("link", ["tcp", "usb"])
async def test_stop_false_mid_scan_turns_laser_off(sim, link, eventually):
    dev = await make_device(sim, link, line_timeout_s=3.0)
    try:
        await dev.connect(2.0)
        await dev.configure(ScanConfig(M, N))
        sim.faults.add("stall", line=2, seconds=0.5)
        started = asyncio.Event()
        scan = asyncio.ensure_future(dev.scan(timeout_s=10.0, progress=lambda *_: started.set()))
        await asyncio.wait_for(started.wait(), 5.0)
        assert sim.laser_on
        await dev.stop(success=False)
        with pytest.raises(errors.AcquisitionError, match="aborted by stop"):
            await scan
        assert await eventually(lambda: not sim.laser_on)
        assert sim.laser_events[-1] == (False, "STOP")
        assert not sim.scans[0].completed
        await asyncio.sleep(0.5)  # the stalled line is discarded by the next connect
        await _clean_rescan(sim, dev)
        await dev.stop(success=True)  # idle stop is acknowledged and harmless
    finally:
        await dev.close()
    await dev.stop(success=False)  # after close: never raises


async def test_close_leaves_no_threads_or_fds():
    before_threads = {t.ident for t in threading.enumerate()}
    before_fds = set(os.listdir("/proc/self/fd"))
    async with ScannerSimulator(synthetic_render, seed=1) as s:
        for link in LINKS:
            dev = await make_device(s, link)
            await dev.connect(2.0)
            await dev.configure(ScanConfig(2, 3))
            await dev.scan(timeout_s=5.0)
            await dev.close()
    await asyncio.sleep(0)
    leaked_threads = [
        t.name for t in threading.enumerate()
        if t.ident not in before_threads and not t.name.startswith("asyncio_")
    ]
    assert leaked_threads == []
    assert set(os.listdir("/proc/self/fd")) - before_fds == set()


async def test_cancelled_scan_turns_laser_off(sim, eventually):
    dev = await make_device(sim, "tcp", line_timeout_s=3.0)
    try:
        await dev.connect(2.0)
        await dev.configure(ScanConfig(M, N))
        sim.faults.add("stall", line=1, seconds=0.3)
        lines_seen = asyncio.Event()

        async def progress(done, total):  # a coroutine progress callback is awaited
            lines_seen.set()

        scan = asyncio.ensure_future(dev.scan(timeout_s=10.0, progress=progress))
        await asyncio.wait_for(lines_seen.wait(), 5.0)
        scan.cancel()
        with pytest.raises(asyncio.CancelledError):
            await scan
        assert await eventually(lambda: not sim.laser_on)
        assert sim.laser_events[-1] == (False, "STOP")
        await asyncio.sleep(0.3)
        await _clean_rescan(sim, dev)
    finally:
        await dev.close()


async def test_bad_serial_path_is_not_connected():
    dev = ScannerDevice.from_url("/dev/tty-no-such-scanner")
    with pytest.raises(errors.NotConnectedError,
                       match="cannot open serial /dev/tty-no-such") as err:
        await dev.connect(1.0)
    assert "permissions" in err.value.hint and err.value.device == "scanner"
    assert not dev.transport.is_open


async def test_usb_reads_whole_packets_and_writes_in_parts(sim):
    import usb.core

    from drivers.scanner.transport import UsbTransport

    backend = sim.usb_backend()
    transport = UsbTransport("usb://1209:4c44", backend=backend, packets_per_read=4)
    await transport.open(2.0)
    try:
        assert transport.read_size == 4 * 512
        # A bulk IN buffer that is not whole packets is refused, as libusb does.
        dev = usb.core.find(idVendor=0x1209, idProduct=0x4C44, backend=backend)
        assert dev.serial_number == "LDS-SIM-0001"
        dev.set_configuration()
        with pytest.raises(usb.core.USBError, match="Overflow"):
            dev.read(0x81, 100, 10)
        usb.util.dispose_resources(dev)
        # 40 kB of zeros (no frames) goes through the 8 kB-per-call endpoint in parts.
        before = backend.bytes_written
        await transport.write(bytes(40_000), 1.0)
        assert backend.bytes_written - before == 40_000
        assert await transport.read(0.05) == b""  # nothing to say: a clean timeout
    finally:
        await transport.close()


async def test_scan_cancelled_as_a_frame_arrives_stops_at_once_with_the_laser_off(
        sim, eventually):
    """A scan task cancelled in the very step its next frame arrives (the PSD read beside
    it failed) must end then: Python 3.11's ``asyncio.wait_for`` returned the frame and
    dropped the cancellation, so the scan ran on to its last line with the laser on."""
    from drivers.scanner import codec

    sim.faults.add("stall", line=3, seconds=30.0)  # the laser stays on while it waits
    dev = await make_device(sim, "tcp")
    await dev.connect(timeout_s=2.0)
    try:
        await dev.configure(ScanConfig(M, N))
        lines: list[int] = []
        task = asyncio.ensure_future(dev.scan_lines(
            timeout_s=60.0, progress=lambda done, total: lines.append(done)))
        assert await eventually(lambda: len(lines) == 3)  # waiting in the stall now
        await asyncio.sleep(0.05)
        assert sim.laser_on
        # The frame the scan waits for and the cancellation land in the same step.
        dev._stream.put_nowait(codec.Frame(99, codec.Ack(codec.MsgType.START, 99), 2))
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await asyncio.wait_for(task, 5.0)
        assert await eventually(lambda: not sim.laser_on)
        assert sim.laser_events[-1] == (False, "STOP")  # the driver's STOP, not the stall's end
    finally:
        await dev.close()

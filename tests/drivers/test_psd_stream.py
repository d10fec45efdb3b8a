"""PSD means in the scanner's LINE stream (protocol 2) against the Modbus read of the same scan.

The scanner simulator's DAQ reads the PSD simulator's means (``psd_source``), so
one scan yields the PSD map twice: in the LINE frames and over Modbus. They must
agree bit for bit; faults on either path must give a clear error with the laser off.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from drivers import errors
from drivers.psd import PsdDevice
from drivers.scanner import ScanConfig, ScannerDevice, codec
from sim.devices.psd import PsdSimulator
from sim.devices.scanner import ScannerSimulator

M, N = 7, 150


  # 150 points: three Modbus reads per block, so a read can fail mid-line


def render(lines: int, points: int) -> SimpleNamespace:
    rng = np.random.default_rng(3)
    a = rng.random((lines, points, 3, 3)).astype(np.float32)
    a *= 0.9 / a.sum(axis=(2, 3), keepdims=True)
    psd = (rng.normal(0, 0.01, (lines, points, 2))).astype(np.float32)
    return SimpleNamespace(deflection_map=a, psd=psd)


@pytest.fixture
async def bench():
    psd_sim = PsdSimulator(seed=5, noise_std=1e-3)
    scan_sim = ScannerSimulator(render, seed=7)
    scan_sim.on_scan_start(lambda r, c: psd_sim.load(r.psd))
    scan_sim.psd_source = lambda r, c: psd_sim.means
    scanner = ScannerDevice.from_url(await scan_sim.serve_tcp())
    psd = PsdDevice.tcp(*await psd_sim.serve_tcp())
    await scanner.connect(timeout_s=2.0)
    await psd.connect()
    try:
        yield SimpleNamespace(scanner=scanner, psd=psd, scan_sim=scan_sim, psd_sim=psd_sim)
    finally:
        await scanner.close()
        await psd.close()
        await scan_sim.close()
        await psd_sim.close()


async def test_info_offers_the_stream_and_the_session_speaks_version_2(bench):
    info = bench.scanner.info
    assert info.protocol == 2 and info.psd_stream


async def test_stream_map_equals_the_modbus_map_bit_for_bit_on_the_same_scan(bench):
    await bench.psd.arm(M, N)
    await bench.scanner.configure(ScanConfig(M, N, psd=True, psd_stream=True, counts=False))
    result = await bench.scanner.scan_lines(timeout_s=5.0)
    assert result.counts is None and result.psd.shape == (M, N, 2)
    over_modbus = await bench.psd.read_means(M, N, timeout_s=5.0)
    assert result.psd.tobytes() == over_modbus.tobytes()
    # ... and both are the PSD's noisy measurement, not the noise-free render.
    assert result.psd.tobytes() == bench.psd_sim.means.tobytes()
    assert not np.array_equal(result.psd, render(M, N).psd)
    assert not bench.scan_sim.laser_on


async def test_stream_with_counts_carries_both(bench):
    await bench.psd.arm(M, N)
    await bench.scanner.configure(ScanConfig(M, N, psd=True, psd_stream=True))
    result = await bench.scanner.scan_lines(timeout_s=5.0)
    assert np.array_equal(result.counts, bench.scan_sim.expected_counts(M, N, scan_index=0))
    assert result.psd.tobytes() == bench.psd_sim.means.tobytes()


async def test_counts_off_scan_draws_no_counts_and_scan_refuses_it(bench):
    await bench.scanner.configure(ScanConfig(M, N, psd=True, counts=False))
    with pytest.raises(errors.DeviceConfigError, match="without counts"):
        await bench.scanner.scan(timeout_s=5.0)
    result = await bench.scanner.scan_lines(timeout_s=5.0)
    assert result.counts is None and result.psd is None
    assert bench.scan_sim.scans[-1].counts.size == 0


@pytest.mark.parametrize(("kind", "match"), [
    ("psd_nan", "PSD mean at point .* is not a finite number"),
    ("psd_corrupt", "CRC mismatch in LINE"),
])
async def test_corrupt_psd_field_is_a_clear_error_with_the_laser_off(
    bench, kind, match, eventually
):
    bench.scan_sim.faults.add(kind, line=3)
    bench.scan_sim.faults.add("stall", line=4, seconds=1.0)  # the laser is still on then
    await bench.psd.arm(M, N)
    await bench.scanner.configure(ScanConfig(M, N, psd=True, psd_stream=True, counts=False))
    with pytest.raises(errors.ProtocolError, match=match) as err:
        await bench.scanner.scan_lines(timeout_s=5.0)
    assert err.value.device == "scanner" and err.value.hint
    assert await eventually(lambda: not bench.scan_sim.laser_on)
    assert bench.scan_sim.laser_events[-1] == (False, "STOP")  # the driver's STOP did it
    # The next scan after the one-shot fault is clean.
    await bench.psd.arm(M, N)
    result = await bench.scanner.scan_lines(timeout_s=5.0)
    assert np.isfinite(result.psd).all()


async def test_modbus_exception_mid_read_is_a_clear_fault(bench):
    await bench.psd.arm(M, N)
    await bench.scanner.configure(ScanConfig(M, N, psd=True, counts=False))
    await bench.scanner.scan_lines(timeout_s=5.0)
    bench.psd_sim.faults.add("exception", after=12, code=4)  # in the middle of line 1 or 2
    with pytest.raises(errors.DeviceFaultError, match="Modbus exception 4") as err:
        await bench.psd.read_means(M, N, timeout_s=5.0)
    assert err.value.hint and not bench.scan_sim.laser_on


async def test_stream_needs_a_psd_on_the_daq(bench):
    bench.scan_sim.psd_source = None
    await bench.scanner.connect(timeout_s=2.0)
    assert not bench.scanner.info.psd_stream
    with pytest.raises(errors.DeviceConfigError, match="no PSD on its DAQ"):
        await bench.scanner.configure(ScanConfig(M, N, psd=True, psd_stream=True))


async def test_version_2_driver_talks_version_1_to_a_version_1_scanner():
    sim = ScannerSimulator(render, seed=7, protocol=1, psd_source=lambda r, c: r.psd)
    dev = ScannerDevice.from_url(await sim.serve_tcp())
    try:
        info = await dev.connect(timeout_s=2.0)
        assert info.protocol == 1 and not info.psd_stream  # v1 INFO: byte 3 is 0
        with pytest.raises(errors.DeviceConfigError, match="protocol 2"):
            await dev.configure(ScanConfig(M, N, psd=True, counts=False))
        await dev.configure(ScanConfig(M, N, psd=True))
        counts = await dev.scan(timeout_s=5.0)
        assert np.array_equal(counts, sim.expected_counts(M, N))
    finally:
        await dev.close()
        await sim.close()


def test_version_2_scanner_answers_a_version_1_host_in_version_1():
    sim = ScannerSimulator(render, seed=7, psd_source=lambda r, c: r.psd)
    session = sim._session_factory("test")
    session.receive(codec.encode(codec.GetInfo(), 1) + codec.encode(
        codec.Configure(M, N, 10.0, True), 2) + codec.encode(codec.Start(), 3))
    frames = []
    while (action := session.next_action()) is not None:
        frames.append(action)
    assert frames and all(f[2] == 1 for f in frames)  # every frame in version 1
    decoded = codec.FrameDecoder().feed(b"".join(frames))
    assert isinstance(decoded[0].message, codec.Info) and decoded[0].message.psd_stream
    lines = [f.message for f in decoded if isinstance(f.message, codec.Line)]
    assert len(lines) == M and all(line.psd == b"" for line in lines)
    # A version-1 scanner refuses a version-2 frame (answering in version 1).
    old = ScannerSimulator(render, seed=7, protocol=1)._session_factory("test")
    old.receive(codec.encode(codec.Start(), 1, 2))
    (reply,) = codec.FrameDecoder().feed(old.next_action())
    assert reply.version == 1 and reply.message.code == codec.ErrorCode.BAD_FRAME

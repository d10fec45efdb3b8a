"""PSD: register-map helpers, and PsdDevice against PsdSimulator over Modbus TCP and RTU."""

from __future__ import annotations

import asyncio
import os
import socket

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import errors
from drivers.psd import PsdDevice, codec
from sim.devices.psd import PsdSimulator

M, N = 4, 150


def means(m: int = M, n: int = N) -> np.ndarray:
    return np.random.default_rng(0).normal(0.0, 0.05, size=(m, n, 2)).astype(np.float32)


# ------------------------------------------------------------------ pure helpers


def test_float_registers_literal_word_orders():
    # 1.0f = 0x3F800000; -2.5f = 0xC0200000
    values = np.array([1.0, -2.5], dtype=np.float32)
    big = codec.floats_to_registers(values, "big")
    little = codec.floats_to_registers(values, "little")
    assert big.tolist() == [0x3F80, 0x0000, 0xC020, 0x0000]
    assert little.tolist() == [0x0000, 0x3F80, 0x0000, 0xC020]
    assert codec.registers_to_floats(big, "big").tolist() == [1.0, -2.5]
    assert codec.registers_to_floats(little, "little").tolist() == [1.0, -2.5]
    # Read with the wrong word order, the value is garbage, not an error.
    assert codec.registers_to_floats(big, "little").tolist() != [1.0, -2.5]
    with pytest.raises(ValueError, match="even number"):
        codec.registers_to_floats([1, 2, 3], "big")
    with pytest.raises(ValueError, match="word_order"):
        codec.check_word_order("middle")


def test_chunks_respect_the_modbus_limit_and_float_pairs():
    parts = codec.chunks(16, 16 + 2 * 1397)
    assert all(c.count <= 124 and c.address % 2 == 0 for c in parts)
    assert sum(c.count for c in parts) == 16 + 2 * 1397
    assert [c.address for c in parts[:3]] == [16, 140, 264]
    assert codec.chunks(0, 0) == []
    with pytest.raises(ValueError, match="outside"):
        codec.chunks(65500, 100)
    with pytest.raises(ValueError, match="limit"):
        codec.chunks(0, 10, limit=126)
    assert codec.max_points_for_map() == 16376


# ------------------------------------------------------------------ over Modbus


@pytest.fixture
async def psd_sim():
    s = PsdSimulator(seed=0)
    try:
        yield s
    finally:
        await s.close()


@pytest.fixture
async def dev(psd_sim):
    """A PsdDevice with default settings on ``psd_sim``'s TCP server, not yet connected."""
    host, port = await psd_sim.serve_tcp()
    device = PsdDevice.tcp(host, port)
    try:
        yield device
    finally:
        await device.close()


@pytest.mark.parametrize("word_order", ["big", "little"])
async def test_read_means_over_tcp_exact(word_order):
    async with PsdSimulator(seed=0, word_order=word_order) as sim:
        host, port = await sim.serve_tcp()
        dev = PsdDevice.tcp(host, port, word_order=word_order, timeout_s=1.0)
        try:
            info = await dev.connect()
            assert (info.max_lines, info.max_points, info.map_version) == (4096, 4096, 3)
            await dev.arm(M, N)
            st = await dev.status()
            assert st.armed and not st.complete and st.lines_done == 0
            w = means()
            sim.load(w)
            st = await dev.status()
            assert st.complete and st.lines_done == M
            got = await dev.read_means(M, N, timeout_s=5.0)
        finally:
            await dev.close()
    assert got.dtype == np.float32 and got.shape == (M, N, 2)
    np.testing.assert_array_equal(got, w)
    # connect, arm, 2 × status, then read_means: config + one status (all lines ready) and
    # per line ceil((16+300)/124) = 3 X reads + ceil(300/124) = 3 Y reads, each an FC 23
    # that selects its line (map version 3: no separate select write).
    assert dev.requests == 1 + 1 + 2 + 1 + 1 + M * (3 + 3)


async def test_word_order_mismatch_gives_wrong_numbers_not_silence(psd_sim):
    host, port = await psd_sim.serve_tcp()
    dev = PsdDevice.tcp(host, port, word_order="little")
    try:
        await dev.connect()
        await dev.arm(1, 8)
        psd_sim.load(means(1, 8))
        got = await dev.read_means(1, 8, timeout_s=2.0)
    finally:
        await dev.close()
    assert not np.allclose(got, means(1, 8), equal_nan=False)


async def test_lines_are_read_as_the_counter_releases_them():
    async with PsdSimulator(seed=0, line_rate_hz=40.0) as sim:
        host, port = await sim.serve_tcp()
        dev = PsdDevice.tcp(host, port)
        try:
            await dev.connect()
            await dev.arm(M, N)
            sim.load(means())
            first = await dev.status()
            got = await dev.read_means(M, N, timeout_s=5.0)
        finally:
            await dev.close()
    assert first.lines_done < M and first.acquiring
    np.testing.assert_array_equal(got, means())


async def test_read_means_times_out_without_data_and_returns_nothing(dev):
    await dev.connect()
    await dev.arm(M, N)
    with pytest.raises(errors.DeviceTimeoutError, match=f"acquired 0 of {M} lines") as err:
        await dev.read_means(M, N, timeout_s=0.2)
    assert "psd=True" in err.value.hint
    with pytest.raises(errors.AcquisitionError, match=r"armed for 4×150, asked to read 5×150"):
        await dev.read_means(5, N, timeout_s=0.2)
    with pytest.raises(errors.DeviceConfigError, match="points=5000 outside"):
        await dev.arm(1, 5000)


async def test_modbus_exception_reply_is_a_clear_fault_and_the_device_carries_on(dev, psd_sim):
    await dev.connect()
    await dev.arm(M, N)
    psd_sim.load(means())
    psd_sim.faults.add("exception", after=3, code=4)
    with pytest.raises(errors.DeviceFaultError,
                       match=r"exception 4 \(SERVER_DEVICE_FAILURE\)") as err:
        await dev.read_means(M, N, timeout_s=2.0)
    assert err.value.device == "psd" and "power-cycle" in err.value.hint
    assert err.value.modbus_exception == 4
    np.testing.assert_array_equal(await dev.read_means(M, N, timeout_s=2.0), means())


async def test_sim_refuses_bad_arm_with_illegal_value(dev):
    info = await dev.connect()
    # Bypass the driver's own check to see the device's answer.
    dev._info = type(info)(info.map_version, 100_000, info.max_points)
    with pytest.raises(errors.DeviceFaultError, match="ILLEGAL_DATA_VALUE"):
        await dev.arm(5000, 10)


async def test_stall_times_out_then_recovers(psd_sim):
    host, port = await psd_sim.serve_tcp()
    dev = PsdDevice.tcp(host, port, timeout_s=0.2)
    try:
        await dev.connect()
        psd_sim.faults.add("stall", seconds=0.5)
        with pytest.raises(errors.DeviceTimeoutError,
                           match=r"no answer to read input registers 2\.\.6"):
            await dev.status()
        await asyncio.sleep(0.4)  # the late reply arrives and is discarded
        await dev.connect()
        assert not (await dev.status()).armed
    finally:
        await dev.close()


async def test_disconnect_is_connection_lost_then_reconnect(dev, psd_sim):
    await dev.connect()
    await dev.arm(M, N)
    psd_sim.load(means())
    psd_sim.faults.add("disconnect", after=2)
    with pytest.raises(errors.ConnectionLostError, match="lost"):
        await dev.read_means(M, N, timeout_s=2.0)
    with pytest.raises(errors.ConnectionLostError, match="connect"):
        await dev.status()
    await dev.connect()
    np.testing.assert_array_equal(await dev.read_means(M, N, timeout_s=2.0), means())


async def test_stop_disarms_and_never_raises(dev, psd_sim):
    await dev.connect()
    await dev.arm(M, N)
    await dev.stop(success=False)
    assert list(psd_sim.armed_events) == [(True, M, N), (False, M, N)]
    assert not (await dev.status()).armed
    await dev.close()
    await dev.stop(success=False)  # closed: no-op


async def test_connect_failures_are_not_connected_errors():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(errors.NotConnectedError, match="cannot connect"):
        await PsdDevice.tcp("127.0.0.1", port, timeout_s=0.5).connect()
    with pytest.raises(errors.NotConnectedError, match="connect"):
        await PsdDevice.tcp("127.0.0.1", port).status()
    with pytest.raises(ValueError, match="unit"):
        PsdDevice.tcp("127.0.0.1", port, unit=300)


async def test_read_means_over_rtu_on_a_pty_pair():
    before_fds = set(os.listdir("/proc/self/fd"))
    async with PsdSimulator(seed=0, word_order="little") as sim:
        path = await sim.serve_rtu_pty()
        dev = PsdDevice.rtu(path, 115_200, word_order="little")
        try:
            await dev.connect(2.0)
            await dev.arm(2, 40)
            sim.load(means(2, 40))
            got = await dev.read_means(2, 40, timeout_s=5.0)
            sim.faults.add("exception", code=2)
            with pytest.raises(errors.DeviceFaultError, match="ILLEGAL_DATA_ADDRESS"):
                await dev.status()
        finally:
            await dev.close()
    np.testing.assert_array_equal(got, means(2, 40))
    await asyncio.sleep(0)
    assert set(os.listdir("/proc/self/fd")) - before_fds == set()


async def test_device_fault_bit_stops_the_read_and_rearm_clears_it(dev, psd_sim):
    await dev.connect()
    await dev.arm(M, N)
    psd_sim.load(means())
    psd_sim.faults.add("device_fault", code=0x21)
    with pytest.raises(errors.DeviceFaultError, match="fault code 33 after 4 of 4 lines") as err:
        await dev.read_means(M, N, timeout_s=2.0)
    assert "trigger" in err.value.hint
    st = await dev.status()
    assert st.fault and st.fault_code == 0x21
    await dev.arm(M, N)
    st = await dev.status()
    assert not st.fault and st.lines_done == 0  # arming starts afresh: no stale data
    psd_sim.load(means())
    np.testing.assert_array_equal(await dev.read_means(M, N, timeout_s=2.0), means())


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.floats(width=32, allow_nan=False), min_size=1, max_size=64),
    st.sampled_from(["big", "little"]),
)
def test_float_register_round_trip_property(values, word_order):
    f = np.array(values, dtype=np.float32)
    regs = codec.floats_to_registers(f, word_order)
    assert regs.dtype == np.uint16 and regs.size == 2 * f.size
    np.testing.assert_array_equal(codec.registers_to_floats(regs.tolist(), word_order), f)

"""The PSD's fast Modbus read path: Modbus TCP framing, pipelined transactions over
parallel connections, the 16-bit fixed-point register map (map version 2)."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.errors import (
    AcquisitionError,
    DeviceConfigError,
    DeviceFaultError,
    ProtocolError,
    StationError,
)
from drivers.psd import PsdDevice, codec, mbtcp
from sim.devices.psd import PsdSimulator

M, N = 5, 300


def means(m: int = M, n: int = N, scale: float = 0.02) -> np.ndarray:
    return np.random.default_rng(1).normal(0, scale, (m, n, 2)).astype(np.float32)


def test_literal_requests_and_responses():
    assert mbtcp.encode_read(7, 1, 4, 32, 124) == bytes.fromhex("0007 0000 0006 01 04 0020 007c")
    assert mbtcp.encode_write(8, 1, 3, [5]) == bytes.fromhex(
        "0008 0000 0009 01 10 0003 0001 02 0005")
    dec = mbtcp.ResponseDecoder()
    read = bytes.fromhex("0007 0000 0007 01 04 04 1234 abcd")
    exc = bytes.fromhex("0009 0000 0003 01 84 02")
    # Split anywhere: frames come out whole.
    got = dec.feed(read[:5]) + dec.feed(read[5:] + exc[:4]) + dec.feed(exc[4:])
    assert got[0] == mbtcp.Reply(7, 1, 4, bytes.fromhex("04 1234 abcd"))
    assert got[0].registers().tolist() == [0x1234, 0xABCD]
    assert got[1] == mbtcp.ExceptionReply(9, 1, 4, 2)
    # FC 23: read 124 holding registers at 16 after writing 5 at 3, one transaction.
    assert mbtcp.encode_read_write(7, 1, 16, 124, 3, [5]) == bytes.fromhex(
        "0007 0000 000d 01 17 0010 007c 0003 0001 02 0005")
    assert mbtcp.Read(23, 16, 124, 3, (5,)).encode(7, 1) == mbtcp.encode_read_write(
        7, 1, 16, 124, 3, [5])
    (rw,) = mbtcp.ResponseDecoder().feed(bytes.fromhex("0007 0000 0007 01 17 04 1234 abcd"))
    assert rw.function == 23 and rw.registers().tolist() == [0x1234, 0xABCD]
    with pytest.raises(ValueError, match="not a valid Modbus read"):
        mbtcp.encode_read(1, 1, 4, 0, 126)
    with pytest.raises(ValueError, match="not a valid Modbus read"):
        mbtcp.encode_read_write(1, 1, 16, 126, 3, [0])
    with pytest.raises(ValueError, match=r"FC 23 writes 1\.\.121"):
        mbtcp.encode_read_write(1, 1, 16, 10, 3, [])
    with pytest.raises(ProtocolError, match="not a Modbus TCP header"):
        mbtcp.ResponseDecoder().feed(bytes.fromhex("0001 0005 0003 01 04 00"))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=80), max_size=10))
def test_fuzz_response_decoder_only_raises_its_own_errors(chunks):
    dec = mbtcp.ResponseDecoder()
    for chunk in chunks:
        try:
            for reply in dec.feed(chunk):
                if isinstance(reply, mbtcp.Reply):
                    try:
                        reply.registers()
                    except ProtocolError as exc:
                        assert exc.device == "psd"
        except ProtocolError as exc:
            assert isinstance(exc, StationError) and exc.hint
            return


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 0xFFFF), min_size=1, max_size=125), st.integers(1, 0xFFFF))
def test_fuzz_register_responses_round_trip(regs, tid):
    body = bytes([4, 2 * len(regs)]) + struct.pack(f">{len(regs)}H", *regs)
    frame = mbtcp.MBAP.pack(tid, 0, 1 + len(body), 1) + body
    (reply,) = mbtcp.ResponseDecoder().feed(frame)
    assert reply.tid == tid and reply.registers().tolist() == regs


@pytest.fixture
async def psd_sim():
    s = PsdSimulator(seed=0, max_points=512)
    yield s
    await s.close()


@pytest.mark.parametrize(("server", "connections", "window"), [
    ("fast", 1, 8), ("fast", 3, 4), ("fast", 0, 1), ("pymodbus", 3, 1), ("pymodbus", 0, 1)])
async def test_every_read_path_gives_the_same_exact_map(psd_sim, server, connections, window):
    host, port = await psd_sim.serve_tcp(server=server)
    dev = PsdDevice.tcp(host, port, connections=connections, window=window, timeout_s=2.0)
    await dev.connect()
    try:
        await dev.arm(M, N)
        w = means()
        psd_sim.load(w)
        got = await dev.read_means(M, N, timeout_s=20.0)
        assert got.tobytes() == w.tobytes()
        # A line of 300 points is 5 + 5 reads in float32: FC 23 reads that select their
        # line (map version 3, bulk reader), or 1 select + FC 4 reads (pymodbus client).
        assert dev.requests >= M * (10 if connections else 11)
    finally:
        await dev.close()


async def test_fixed16_halves_the_requests_and_is_exact_to_its_lsb(psd_sim):
    host, port = await psd_sim.serve_tcp()
    results = {}
    for fmt in ("float32", "fixed16"):
        dev = PsdDevice.tcp(host, port, data_format=fmt)
        info = await dev.connect()
        assert info.map_version == 3 and info.fixed_shift == 15
        await dev.arm(M, N)
        psd_sim.load(means())
        before = dev.requests
        results[fmt] = (await dev.read_means(M, N, timeout_s=10.0), dev.requests - before)
        await dev.close()
    (w32, n32), (w16, n16) = results["float32"], results["fixed16"]
    assert w32.tobytes() == means().tobytes()
    lsb = 2.0 ** -15
    np.testing.assert_array_equal(w16, np.rint(means().astype(np.float64) / lsb) * lsb)
    # 300 points: float32 1 + 5 + 5 requests a line, fixed16 1 + 3 + 3.
    assert n16 < 0.65 * n32


async def test_fixed16_out_of_range_is_a_clear_error(psd_sim):
    host, port = await psd_sim.serve_tcp()
    dev = PsdDevice.tcp(host, port, data_format="fixed16")
    await dev.connect()
    try:
        await dev.arm(M, N)
        w = means()
        w[2, 17, 1] = 1.5  # beyond ±32767 / 2**15
        psd_sim.load(w)
        with pytest.raises(AcquisitionError, match="line 2: PSD mean at point 17 is outside"):
            await dev.read_means(M, N, timeout_s=10.0)
    finally:
        await dev.close()


async def test_map_version_1_device_reads_float32_and_refuses_fixed16():
    sim = PsdSimulator(seed=0, max_points=512, map_version=1)
    host, port = await sim.serve_tcp()
    try:
        with pytest.raises(DeviceConfigError, match="no 16-bit means"):
            await PsdDevice.tcp(host, port, data_format="fixed16").connect()
        dev = PsdDevice.tcp(host, port)
        assert (await dev.connect()).map_version == 1
        await dev.arm(M, N)
        sim.load(means())
        assert (await dev.read_means(M, N, timeout_s=10.0)).tobytes() == means().tobytes()
        await dev.close()
    finally:
        await sim.close()


def test_codec_fixed_point_round_trip():
    v = np.array([0.0, 2**-15, -1.0, 0.999, 1.0, np.nan, -1.0001], np.float32)
    raw = codec.floats_to_fixed(v, 15)
    assert raw.view(np.int16).tolist() == [0, 1, -32768, 32735, -32768, -32768, -32768]
    back = codec.fixed_to_floats(raw, 15)
    assert back[0] == 0 and back[1] == 2**-15 and back[3] == np.float32(32735 / 32768)
    # -1.0 is -32768: reserved for "invalid", so it reads as NaN, like 1.0 and NaN itself.
    assert np.isnan(back[[2, 4, 5, 6]]).all()


def test_reader_validates_its_numbers():
    with pytest.raises(ValueError, match="connections"):
        mbtcp.PipelinedReader("127.0.0.1", 1, connections=17)
    with pytest.raises(ValueError, match="window"):
        PsdDevice.tcp("127.0.0.1", 1, window=0)


async def test_map_version_3_reads_each_page_with_fc23_and_equals_version_2_bit_for_bit():
    """Map v3 (FC 23: each read selects its line, pipelined across lines) and map v2
    (select, then read, line by line) give the same map; v3 sends no select writes."""
    w = means(40, N)
    got, requests = {}, {}
    for version in (2, 3):
        sim = PsdSimulator(seed=0, max_points=512, map_version=version)
        dev = PsdDevice.tcp(*await sim.serve_tcp(), window=16)
        try:
            assert (await dev.connect()).map_version == version
            dev.lines_per_batch = 7  # batches that end mid-map
            await dev.arm(40, N)
            sim.load(w)
            before = dev.requests
            got[version] = await dev.read_means(40, N, timeout_s=20.0)
            requests[version] = dev.requests - before
        finally:
            await dev.close()
            await sim.close()
    assert got[2].tobytes() == got[3].tobytes() == w.tobytes()
    # v2: config + status (all 40 lines ready) + 40 × (select + 10 reads); v3: the same
    # without the selects, in 6 batches.
    assert requests[2] == 1 + 1 + 40 * 11
    assert requests[3] == 1 + 1 + 40 * 10


async def test_modbus_exception_mid_pipelined_read_is_a_clear_fault_then_reads_again(psd_sim):
    host, port = await psd_sim.serve_tcp()
    dev = PsdDevice.tcp(host, port, window=16)
    await dev.connect()
    try:
        await dev.arm(M, N)
        psd_sim.load(means())
        # Request 25 of the map is a read of line 2 (config, status, then 10 a line).
        psd_sim.faults.add("exception", after=25, code=4)
        with pytest.raises(DeviceFaultError, match=r"Modbus exception 4 \(SERVER_DEVICE_FAILURE"
                           r"\)") as err:
            await dev.read_means(M, N, timeout_s=10.0)
        assert "(FC 23)" in str(err.value) and "= [2]" in str(err.value) and err.value.hint
        # The answers still in flight were drained: the link is in step and reads again.
        assert (await dev.read_means(M, N, timeout_s=10.0)).tobytes() == means().tobytes()
    finally:
        await dev.close()

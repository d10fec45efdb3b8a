"""LfgClient against the simulated display app: round trips, faults, recovery."""

from __future__ import annotations

import asyncio
import socket

import numpy as np
import pytest

from drivers import errors
from drivers.lfg import LfgClient, LfgInfo, n_bits, stripe_pattern
from drivers.lfg.codec import Encoding, ErrorCode
from drivers.lfg.patterns import decode_bits
from sim.devices.lfg import LfgSimulator

DISPLAY = (37, 50)  # not powers of two: exercises the code-bit limits


def level(v: int) -> np.float32:
    return np.float32(v) / np.float32(255)


@pytest.fixture
async def sim():
    s = LfgSimulator(display=DISPLAY, lens_grid=(4, 5), lens_pitch_px=9.5, f_ml_mm=3.0, seed=0)
    await s.start()
    yield s
    await s.close()


@pytest.fixture
async def client(sim):
    c = LfgClient("127.0.0.1", sim.port, timeout_s=0.5, heartbeat_s=0.1)
    await c.connect(timeout_s=2.0)
    yield c
    await c.close()


async def test_connect_reports_geometry(client, sim):
    assert client.info == LfgInfo(DISPLAY, (4, 5), 9.5, 3.0, sim.model)
    assert client.info.code_bits == {"u": 6, "v": 6}
    assert client.connected


async def test_from_url_and_context_manager(sim):
    c = LfgClient.from_url(sim.url, heartbeat_s=0)
    assert (c.host, c.port) == ("127.0.0.1", sim.port)
    async with c:
        assert c.info.display == DISPLAY
    assert not c.connected
    with pytest.raises(ValueError, match="tcp://host:port"):
        LfgClient.from_url("udp://x:1")


async def test_set_pixels_encodings_and_coordinates_give_the_same_display(client, sim):
    rng = np.random.default_rng(0)
    mask = rng.random(DISPLAY) < 0.2
    displays = []
    for enc in (*Encoding, None):
        await client.set_pixels(mask, 128, encoding=enc)
        displays.append(sim.display)
    coords = np.argwhere(mask)
    await client.set_pixels(coords, 128)
    displays.append(sim.display)
    expect = mask.astype(np.float32) * level(128)
    for d in displays:
        assert d.dtype == np.float32 and d.shape == DISPLAY
        assert np.array_equal(d, expect)
    # Coordinates with duplicates light each pixel once; an empty set is dark.
    await client.set_pixels(np.array([[3, 4], [3, 4]]), 255)
    assert sim.display.sum() == 1.0 and sim.display[3, 4] == 1.0
    await client.set_pixels(np.zeros((0, 2), dtype=int))
    assert not sim.display.any()


@pytest.mark.parametrize("kind", ["gray", "binary"])
async def test_patterns_and_complements_encode_every_pixel(client, sim, kind):
    for axis in ("u", "v"):
        nb = client.info.code_bits[axis]
        planes = []
        for bit in range(nb):
            await client.set_pattern(kind, axis, bit)
            on = sim.display.copy()
            await client.set_pattern(kind, axis, bit, inverted=True)
            off = sim.display.copy()
            assert np.array_equal(on + off, np.ones(DISPLAY, dtype=np.float32))
            assert np.array_equal(on > 0, stripe_pattern(DISPLAY, kind=kind, axis=axis, bit=bit))
            planes.append(on > off)
        coords = decode_bits(np.stack(planes), kind=kind)
        grid = np.indices(DISPLAY)
        assert np.array_equal(coords, grid[1] if axis == "u" else grid[0])


async def test_pattern_bit_limit_is_checked_before_sending(client, sim):
    before = sim.requests["SET_PATTERN"]
    with pytest.raises(errors.DeviceConfigError, match=r"bit 6 outside 0..5 for axis u"):
        await client.set_pattern("gray", "u", n_bits(DISPLAY[1]))
    assert sim.requests["SET_PATTERN"] == before


async def test_image_fill_clear_and_frame_counter(client, sim):
    seen = []
    unsubscribe = sim.on_change(lambda d, seq: seen.append((float(d.max()), seq)))
    img = np.random.default_rng(1).integers(0, 256, DISPLAY, dtype=np.uint8)
    s1 = await client.set_image(img)
    assert np.array_equal(sim.display, img.astype(np.float32) / np.float32(255))
    s2 = await client.fill(51)
    assert np.all(sim.display == level(51))
    s3 = await client.clear()
    assert not sim.display.any()
    assert (s2, s3) == (s1 + 1, s1 + 2) and client.display_seq == s3
    assert await client.heartbeat() == s3  # a probe changes nothing
    assert [seq for _, seq in seen] == [s1, s2, s3]
    unsubscribe()
    with pytest.raises(ValueError, match="read-only"):
        sim.display[0, 0] = 1.0


async def test_input_validation(client):
    with pytest.raises(ValueError, match="display's shape"):
        await client.set_pixels(np.zeros((3, 3), dtype=bool))
    with pytest.raises(errors.DeviceConfigError, match="outside the 37x50 display"):
        await client.set_pixels(np.array([[0, 50]]))
    with pytest.raises(ValueError, match=r"int \(P, 2\)"):
        await client.set_pixels(np.zeros(DISPLAY, dtype=np.float32))
    with pytest.raises(ValueError, match="uint8"):
        await client.set_image(np.zeros(DISPLAY, dtype=np.uint16))


async def test_concurrent_requests_are_matched_by_id(client, sim):
    seqs = await asyncio.gather(*(client.fill(v) for v in range(10)))
    assert sorted(seqs) == seqs and len(set(seqs)) == 10


async def test_err_reply_becomes_device_fault_with_meaning(client, sim):
    before = sim.display
    sim.faults.error_next(ErrorCode.DISPLAY_FAULT, message="screen off")
    with pytest.raises(errors.DeviceFaultError, match=r"DISPLAY_FAULT.*screen off") as info:
        await client.fill(200)
    assert info.value.error_code == ErrorCode.DISPLAY_FAULT
    assert "check the display device" in info.value.hint and info.value.device == "lfg"
    assert sim.display is before
    await client.fill(200)  # the connection is still good


async def test_tcp_reset_is_a_clear_error_and_reconnect_recovers(client, sim):
    sim.faults.reset_next()
    with pytest.raises(errors.ConnectionLostError, match="lost while receiving"):
        await client.fill(9)
    assert not client.connected
    with pytest.raises(errors.ConnectionLostError, match="reconnect"):
        await client.clear()  # fails fast, no hanging
    await client.connect(timeout_s=2.0)
    await client.fill(9)
    assert np.all(sim.display == level(9))
    assert sim.connections == 2


async def test_stall_times_out_then_heartbeat_declares_the_app_dead(client, sim):
    sim.faults.stall()
    with pytest.raises(errors.DeviceTimeoutError, match=r"no reply to FILL .* within 0.5 s"):
        await client.fill(1)
    for _ in range(40):
        if not client.connected:
            break
        await asyncio.sleep(0.05)
    with pytest.raises(errors.ConnectionLostError, match="no heartbeat reply"):
        await client.fill(1)
    sim.faults.unstall()
    await client.connect(timeout_s=2.0)
    assert await client.fill(2) >= 1


async def test_corrupted_reply_is_rejected_and_the_link_resynchronises(client, sim):
    sim.faults.corrupt_next(nbytes=2)
    with pytest.raises(errors.ProtocolError, match="dropped"):
        await client.fill(3)
    assert client.connected
    assert np.all(sim.display == level(3))  # the app did execute it
    sim.faults.garbage_next(20)
    with pytest.raises(errors.ProtocolError, match="dropped"):
        await client.fill(4)
    await client.fill(5)
    assert np.all(sim.display == level(5))


async def test_corrupted_request_is_reported_by_the_app(client, sim):
    transport = client._transport
    original = transport.write

    async def corrupt_once(data: bytes) -> None:
        transport.write = original
        await original(data[:-1] + bytes([data[-1] ^ 0xFF]))  # break the payload CRC

    transport.write = corrupt_once
    with pytest.raises(errors.DeviceTimeoutError,
                       match=r"reported a corrupted request.*CRC mismatch"):
        await client.fill(6)
    assert client.bad_frames_reported == 1 and not sim.display.any()  # not executed
    await client.fill(6)
    assert np.all(sim.display == level(6))


async def test_lost_and_duplicated_replies(client, sim):
    sim.faults.drop_next()
    with pytest.raises(errors.DeviceTimeoutError, match="no reply to FILL"):
        await client.fill(7)
    assert np.all(sim.display == level(7))  # executed, only the reply was lost
    sim.faults.duplicate_next()
    first = await client.fill(8)
    second = await client.fill(9)
    assert second == first + 1 and client.unmatched_replies == 1
    assert np.all(sim.display == level(9))


async def test_late_reply_after_timeout_is_not_taken_for_the_next(sim):
    sim.ack_delay_s = 0.3
    c = LfgClient("127.0.0.1", sim.port, timeout_s=0.1, heartbeat_s=0)
    await c.connect(timeout_s=2.0)
    try:
        with pytest.raises(errors.DeviceTimeoutError):
            await c.fill(1)
        sim.ack_delay_s = 0.0
        seq = await c.fill(2, timeout_s=2.0)
        assert seq == sim.display_seq and c.unmatched_replies == 1
    finally:
        await c.close()


async def test_connect_to_nothing_is_not_connected_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    c = LfgClient("127.0.0.1", port)
    with pytest.raises(errors.NotConnectedError, match="cannot connect"):
        await c.connect(timeout_s=1.0)
    with pytest.raises(errors.NotConnectedError, match="connect"):
        await c.fill(1)
    await c.stop(success=False)  # never raises, even unconnected
    await c.close()


async def test_stop_false_darkens_and_never_raises(client, sim):
    await client.fill(255)
    await client.stop(success=True)
    assert sim.display.all()
    await client.stop(success=False)
    assert not sim.display.any()
    sim.faults.reset_next()
    await client.stop(success=False)  # the reset is swallowed and logged
    await client.close()
    await client.close()  # idempotent


# -- the client against a hostile server ------------------------------------------------


def _hostile_reply_round(reply: bytes, then_close: bool) -> None:
    """Connect normally, then answer a FILL with ``reply``; the call must end in our errors."""
    from drivers.lfg import codec

    async def scenario() -> None:
        handlers: set[asyncio.Task] = set()

        async def handle(reader, writer):
            handlers.add(asyncio.current_task())
            dec = codec.FrameDecoder()
            try:
                while True:
                    data = await reader.read(65536)
                    if not data:
                        return
                    for frame in dec.feed(data):
                        if frame.type == codec.MsgType.INFO:
                            info = codec.InfoReply((4, 4), (1, 1), 4.0, 3.0, "hostile")
                            writer.write(codec.encode_message(info, frame.request_id))
                        else:
                            writer.write(reply)
                            if then_close:
                                return
                        await writer.drain()
            except (ConnectionError, OSError):
                return
            finally:
                writer.close()

        server = await asyncio.start_server(handle, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        c = LfgClient("127.0.0.1", port, timeout_s=0.05, heartbeat_s=0)
        try:
            await c.connect(timeout_s=2.0)
            try:
                await c.fill(1)
            except (errors.ProtocolError, errors.DeviceTimeoutError, errors.ConnectionLostError,
                    errors.DeviceFaultError):
                pass
        finally:
            await c.close()
            if handlers:
                await asyncio.wait(handlers, timeout=2.0)
            server.close()
            await server.wait_closed()

    asyncio.run(asyncio.wait_for(scenario(), 10.0))


def test_arbitrary_replies_end_in_driver_errors_without_hanging():
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    @settings(
        derandomize=True,
        max_examples=25,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(reply=st.binary(max_size=64), then_close=st.booleans())
    def check(reply, then_close):
        _hostile_reply_round(reply, then_close)

    check()

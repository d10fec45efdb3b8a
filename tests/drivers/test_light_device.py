"""drivers.light.LightController against sim.devices.light on its real wire (TCP 127.0.0.1:0)."""

from __future__ import annotations

import numpy as np
import pytest

from drivers import errors
from drivers.light import LightController
from sim.devices.light import LightSimulator


@pytest.fixture
async def rig():
    sim = LightSimulator(channels=20, seed=0)
    url = await sim.start()
    dev = LightController.from_url(url, timeout_s=0.5)
    try:
        yield sim, dev
    finally:
        await dev.close()
        await sim.close()


async def test_contract_attributes_and_identify(rig):
    _, dev = rig
    assert dev.name == "light" and dev.info is None and not dev.connected
    info = await dev.connect(timeout_s=2.0)
    assert dev.connected and dev.info == info
    assert (info.channels, info.max_pct, info.model) == (20, 100.0, "LFI-LED32")
    await dev.close()
    assert dev.info is None and not dev.connected
    with pytest.raises(errors.NotConnectedError, match="connect"):
        await dev.enable([1])


async def test_one_channel_at_a_time_series(rig):
    sim, dev = rig
    await dev.connect()
    await dev.set_intensity(3, 50.0)
    seen = []
    for ch in range(1, 21):
        assert await dev.enable([ch]) == {ch}
        seen.append(sim.output.copy())
    out = np.stack(seen)
    expected = np.eye(20, dtype=np.float32)
    expected[2, 2] = 0.5
    np.testing.assert_allclose(out, expected)
    st = await dev.status()
    assert st.on == {20} and not st.faults and st.last_fault == 0
    await dev.trigger([1, 2])
    assert sim.lit == {20, 1, 2}
    await dev.all_off()
    assert not sim.output.any()


async def test_out_of_range_is_refused_before_the_wire(rig):
    sim, dev = rig
    await dev.connect()
    before = sum(sim.requests.values())
    with pytest.raises(errors.DeviceConfigError, match=r"channel 21 outside 1\.\.20"):
        await dev.enable([21])
    with pytest.raises(errors.DeviceConfigError, match="intensity"):
        await dev.set_intensity(1, 120.0)
    with pytest.raises(errors.DeviceConfigError, match="pulse"):
        await dev.set_pulse(1, 0)
    assert sum(sim.requests.values()) == before


async def test_channel_fault_gives_clear_error_and_all_off(rig):
    sim, dev = rig
    await dev.connect()
    await dev.enable([2, 3])
    sim.faults.channel_fault(5)
    with pytest.raises(errors.DeviceFaultError, match=r"CHANNEL_FAULT.*channel 5") as err:
        await dev.enable([5])
    assert err.value.device_code == 20 and "clear_faults" in err.value.hint
    assert not sim.output.any()
    st = await dev.status()
    assert st.faults == {5} and st.on == frozenset()
    with pytest.raises(errors.DeviceFaultError, match="FAULT_LATCHED"):
        await dev.enable([1])
    sim.faults.clear()
    await dev.clear_faults()
    assert await dev.enable([1]) == {1}


async def test_disconnect_mid_series_is_connection_lost_and_dark(rig):
    sim, dev = rig
    await dev.connect()
    await dev.enable([4])
    assert sim.output.any()
    sim.faults.reset_next()
    with pytest.raises(errors.ConnectionLostError, match="lost"):
        await dev.enable([5])
    assert not dev.connected
    assert not sim.output.any()  # the controller switches off when the link drops
    await dev.stop(success=False)  # reconnects and sends AO; never raises
    assert dev.connected and not sim.output.any()


async def test_corrupt_reply_is_protocol_error_then_stop_makes_safe(rig):
    sim, dev = rig
    await dev.connect()
    sim.faults.corrupt_next()
    with pytest.raises(errors.ProtocolError):
        await dev.enable([6])
    assert sim.output.any()  # the command itself was executed; the answer was damaged
    await dev.stop(success=False)
    assert not sim.output.any()
    assert await dev.enable([7]) == {7}  # the connection stays usable


async def test_stalled_controller_times_out_and_late_reply_is_dropped(rig):
    sim, dev = rig
    await dev.connect()
    sim.faults.stall()
    with pytest.raises(errors.DeviceTimeoutError, match=r"no reply to EN within 0\.2 s"):
        await dev.enable([1], timeout_s=0.2)
    sim.faults.unstall()
    assert await dev.enable([2]) == {2}


async def test_stop_never_raises_when_the_controller_is_gone(rig):
    sim, dev = rig
    await dev.connect()
    await sim.close()
    await dev.stop(success=False)  # logs, does not raise

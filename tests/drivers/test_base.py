"""The device contract (drivers/base.py): every driver is a Device whose ``info`` is None
while it is not connected and never raises; DeviceSet connects concurrently and names
every failure; one DeviceFaultError carries the device's own code."""

from __future__ import annotations

import asyncio

import pytest

from drivers.base import Device, DeviceSet, DevicesNotConnectedError
from drivers.camera import GenICamCamera
from drivers.errors import DeviceFaultError, NotConnectedError
from drivers.lfg import LfgClient
from drivers.psd import PsdDevice
from drivers.scanner import ScannerDevice


def _unconnected_drivers() -> dict[str, object]:
    from sim.devices.camera import SimCamera

    return {
        "scanner": ScannerDevice.from_url("loop://"),
        "psd": PsdDevice.tcp("127.0.0.1", 1),
        "lfg": LfgClient("127.0.0.1", 1),
        "camera": GenICamCamera([]),
        "sim-camera": SimCamera(lambda: (None, (4, 4))),
    }


@pytest.mark.parametrize("kind", list(_unconnected_drivers()))
def test_every_driver_is_a_device_and_info_is_none_before_connect(kind):
    dev = _unconnected_drivers()[kind]
    assert isinstance(dev, Device)
    assert isinstance(dev.name, str) and dev.name
    assert dev.info is None  # never raises, however the driver stores it
    assert dev.connected is False


def test_device_fault_error_carries_the_device_code_under_every_old_name():
    exc = DeviceFaultError("refused", device="psd", hint="check", device_code=4)
    assert exc.device_code == exc.modbus_exception == exc.error_code == 4
    assert exc.code == "device_fault" and exc.to_dict()["device"] == "psd"
    assert DeviceFaultError("no number").device_code is None


class _Dev:
    def __init__(self, name: str, *, fail: Exception | None = None, delay: float = 0.0,
                 stop_fails: bool = False) -> None:
        self.name, self.fail, self.delay, self.stop_fails = name, fail, delay, stop_fails
        self.info: object | None = None
        self.calls: list[str] = []

    @property
    def connected(self) -> bool:
        return self.info is not None

    async def connect(self, timeout_s: float = 1.0) -> object:
        self.calls.append("connect")
        await asyncio.sleep(self.delay)
        if self.fail is not None:
            raise self.fail
        self.info = {"name": self.name}
        return self.info

    async def stop(self, success: bool = True) -> None:
        self.calls.append(f"stop({success})")
        if self.stop_fails:
            raise OSError("link gone")

    async def close(self) -> None:
        self.calls.append("close")
        self.info = None


async def test_connect_all_is_concurrent_and_names_every_failure():
    ok = _Dev("scanner", delay=0.2)
    bad = _Dev("psd", delay=0.2, fail=NotConnectedError("no answer", device="psd"))
    worse = _Dev("lfg", delay=0.2, fail=OSError("refused"))
    devices = DeviceSet(scanner=ok, psd=bad, lfg=worse)
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    with pytest.raises(DevicesNotConnectedError) as err:
        await devices.connect_all(timeout_s=1.0)
    assert loop.time() - t0 < 0.5  # concurrently, not 3 × 0.2 s
    assert set(err.value.errors) == {"psd", "lfg"}
    assert isinstance(err.value.errors["lfg"], OSError)
    assert "psd" in str(err.value) and "lfg" in str(err.value)
    assert isinstance(err.value, NotConnectedError) and err.value.device == "station"
    assert ok.connected  # the good device is connected nonetheless
    assert devices.status() == {"scanner": True, "psd": False, "lfg": False}


async def test_connect_all_subset_with_reconnect_closes_first():
    a, b = _Dev("a"), _Dev("b")
    devices = DeviceSet(a=a, b=b)
    await devices.connect_all(timeout_s=1.0, kinds=["b", "nope"], reconnect=True)
    assert a.calls == [] and b.calls == ["close", "connect"]


async def test_connect_all_bounds_a_driver_that_ignores_its_timeout():
    slow = _Dev("slow", delay=30.0)
    with pytest.raises(DevicesNotConnectedError) as err:
        await DeviceSet(slow=slow).connect_all(timeout_s=0.05)
    assert err.value.device == "slow" and err.value.errors["slow"].code == "timeout"


async def test_connect_all_rejects_a_non_positive_timeout():
    with pytest.raises(ValueError, match="timeout_s"):
        await DeviceSet().connect_all(timeout_s=0)


async def test_make_safe_and_close_all_never_raise():
    a, b = _Dev("a", stop_fails=True), _Dev("b")
    devices = DeviceSet(a=a, b=b)
    await devices.connect_all(timeout_s=1.0)
    await devices.make_safe_all()
    await devices.close_all()
    assert a.calls == ["connect", "stop(False)", "close"]
    assert b.calls == ["connect", "stop(False)", "close"]
    assert not a.connected and not b.connected

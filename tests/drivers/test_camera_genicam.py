"""GenICamCamera against viky.cti (the GenTL producer in the genicam wheel) and a
scripted fake harvester for the software-trigger path Viky lacks."""

from __future__ import annotations

from collections import deque
from pathlib import Path

import genicam
import numpy as np
import pytest
from genicam.gentl import GenericException as GenTLError
from genicam.gentl import TimeoutException

from drivers.camera import Camera, CameraInfo, GenICamCamera, encode_frame
from drivers.errors import (
    AcquisitionError,
    DeviceConfigError,
    DeviceTimeoutError,
    NotConnectedError,
)

VIKY = Path(genicam.__file__).resolve().parent / "viky.cti"


# -- Viky ---------------------------------------------------------------------------


@pytest.fixture
async def viky():
    cam = GenICamCamera(VIKY, device=0, name="camera")
    yield cam
    await cam.close()


async def test_viky_connect_configure_snap(viky):
    assert isinstance(viky, Camera)
    info = await viky.connect(timeout_s=20.0)
    assert isinstance(info, CameraInfo)
    assert info.model == "Machine Vision Games Ltd. Viky" and info.serial == "0"
    assert info.trigger == "free-run"
    # Viky has no trigger or exposure nodes: they are named, not silently ignored.
    assert set(info.missing_features) == {
        "TriggerSelector",
        "TriggerMode",
        "TriggerSource",
        "TriggerSoftware",
        "ExposureTime",
    }
    assert info.pixel_formats == ("Mono8",)  # RGBa8 is offered too, but not monochrome
    with pytest.raises(DeviceConfigError, match=r"'Mono12' not available.*\['Mono8'\]"):
        await viky.configure(exposure_us=1000.0)
    await viky.configure(exposure_us=1000.0, pixel_format="Mono8")
    assert viky.exposure_us is None and viky.info.bit_depth == 8
    await viky.set_feature("Width", 160)
    await viky.set_feature("Height", 120)
    img = await viky.snap(timeout_s=5.0)
    assert img.dtype == np.uint16 and img.shape == (120, 160)
    assert (viky.info.width, viky.info.height) == (160, 120)
    assert int(img.max()) <= 255 and int(img.max()) > int(img.min())  # Viky draws a ball
    with pytest.raises(DeviceConfigError, match="no feature 'NoSuchNode'"):
        await viky.set_feature("NoSuchNode", 1)


async def test_viky_timeout_rebuilds_the_acquirer_and_recovers(viky):
    await viky.connect(timeout_s=20.0)
    await viky.configure(exposure_us=1000.0, pixel_format="Mono8")
    await viky.set_feature("AcquisitionFrameRate", 1.0)  # first frame ~1 s after start
    with pytest.raises(DeviceTimeoutError, match=r"no frame within 0.1 s \(free-run mode\)"):
        await viky.snap(timeout_s=0.1)
    assert viky.rebuilds == 1
    # The rebuilt acquirer got the stored settings back.
    assert await viky.get_feature("AcquisitionFrameRate") == 1.0
    await viky.set_feature("AcquisitionFrameRate", 100.0)
    assert (await viky.snap(timeout_s=5.0)).shape == (viky.info.height, viky.info.width)


async def test_viky_device_selection_and_errors():
    cam = GenICamCamera(cti=str(VIKY), serial="1")  # as station.runtime builds it
    try:
        info = await cam.connect(timeout_s=20.0)
        assert info.serial == "1"
    finally:
        await cam.close()
    cam = GenICamCamera(VIKY, device={"serial_number": "nope"})
    with pytest.raises(NotConnectedError, match="not among 3 found"):
        await cam.connect(timeout_s=20.0)
    await cam.close()
    missing = GenICamCamera("/nonexistent/producer.cti")
    with pytest.raises(NotConnectedError, match="does not exist"):
        await missing.connect()
    await missing.close()
    with pytest.raises(NotConnectedError, match="connect"):
        await missing.snap(timeout_s=1.0)


# -- a scripted producer with software trigger ----------------------------------------


class Node:
    def __init__(self, value=None, symbolics=(), lo=None, hi=None, on_execute=None):
        self._value, self.symbolics, self.min, self.max = value, tuple(symbolics), lo, hi
        self.on_execute = on_execute
        self.writes = []

    @property
    def value(self):
        return self._value

    @value.setter
    def value(self, v):
        if self.symbolics and v not in self.symbolics:
            raise ValueError(v)
        self.writes.append(v)
        self._value = v

    def execute(self):
        self.on_execute()


class NodeMap:
    def __init__(self, nodes):
        self._nodes = nodes

    def has_node(self, name):
        return name in self._nodes

    def get_node(self, name):
        return self._nodes[name]

    def __getattr__(self, name):
        try:
            return self._nodes[name]
        except KeyError:
            raise AttributeError(name) from None


class Component:
    def __init__(self, fmt, w, h):
        self.data_format, self.width, self.height = fmt, w, h
        self.x_padding, self.data_offset = 0, 0


class Buffer:
    def __init__(self, ia, raw, fmt, w, h):
        self.ia, self.module = ia, type("Raw", (), {})()
        self.module.raw_buffer = raw
        self.payload = type("Payload", (), {"components": [Component(fmt, w, h)]})()

    def queue(self):
        # The producer re-uses the memory at once: a driver that kept a view would see zeros.
        self.module.raw_buffer[:] = bytes(len(self.module.raw_buffer))
        self.ia.queued += 1

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.queue()


class Acquirer:
    W, H = 8, 4

    def __init__(self, script):
        self.script = script
        self.acquiring = False
        self.ready = deque()
        self.queued = 0
        self.frames = 0
        self.min_num_buffers = 1
        self.num_buffers = 1
        n = {
            "Width": Node(self.W),
            "Height": Node(self.H),
            "PixelFormat": Node("Mono8", ("Mono8", "Mono12", "Mono12Packed")),
            "TriggerSelector": Node("AcquisitionStart", ("AcquisitionStart", "FrameStart")),
            "TriggerMode": Node("Off", ("Off", "On")),
            "TriggerSource": Node("Line1", ("Line1", "Software")),
            "TriggerSoftware": Node(on_execute=self._trigger),
            "ExposureAuto": Node("Continuous", ("Off", "Continuous")),
            "ExposureTime": Node(5000.0, lo=10.0, hi=1e6),
            "DeviceModelName": Node("GO-5000M-PGE"),
            "DeviceVendorName": Node("JAI Corporation"),
            "DeviceSerialNumber": Node("U5001"),
        }
        self.nodes = n
        self.remote_device = type("Remote", (), {"node_map": NodeMap(n)})()

    def _frame(self, value):
        fmt = self.nodes["PixelFormat"].value
        img = np.full((self.H, self.W), value, dtype=np.uint16)
        return Buffer(self, bytearray(encode_frame(img, fmt)), fmt, self.W, self.H)

    def _trigger(self):
        self.frames += 1
        if self.script.get("fail") != "timeout":
            self.ready.append(self._frame(100 + self.frames))

    def start(self):
        self.acquiring = True

    def stop(self):
        self.acquiring = False

    def is_acquiring(self):
        return self.acquiring

    def destroy(self):
        self.script["destroyed"] += 1

    def try_fetch(self, *, timeout):
        return self.ready.popleft() if self.ready else None

    def fetch(self, *, timeout):
        assert timeout > 0
        if self.script.get("fail") == "gentl":
            raise GenTLError("link down")
        if not self.ready:
            raise TimeoutException("no buffer")
        return self.ready.popleft()


class Harvester:
    def __init__(self, script):
        self.script = script
        self.device_info_list = [type("DI", (), {"model": "GO", "serial_number": "U5001"})()]

    def add_file(self, path):
        self.script["files"].append(path)

    def update(self):
        pass

    def create(self, key):
        ia = Acquirer(self.script)
        self.script["acquirers"].append(ia)
        return ia

    def reset(self):
        self.script["reset"] += 1


@pytest.fixture
def script():
    return {"files": [], "acquirers": [], "destroyed": 0, "reset": 0}


@pytest.fixture
async def fake(script):
    cam = GenICamCamera(VIKY, harvester_factory=lambda: Harvester(script))
    yield cam
    await cam.close()


async def test_software_trigger_configuration(fake, script):
    info = await fake.connect()
    assert info.trigger == "software" and info.missing_features == ()
    assert info.model == "JAI Corporation GO-5000M-PGE" and info.serial == "U5001"
    assert info.pixel_formats == ("Mono8", "Mono12", "Mono12Packed")
    await fake.configure(exposure_us=2500.0, pixel_format="Mono12Packed")
    n = script["acquirers"][0].nodes
    assert n["TriggerSelector"].value == "FrameStart"
    assert (n["TriggerMode"].value, n["TriggerSource"].value) == ("On", "Software")
    assert n["ExposureAuto"].value == "Off" and n["ExposureTime"].value == 2500.0
    assert fake.info.bit_depth == 12 and script["acquirers"][0].acquiring  # armed
    with pytest.raises(DeviceConfigError, match=r"exposure 5.0 us outside the camera's 10.0"):
        await fake.configure(exposure_us=5.0, pixel_format="Mono12")


async def test_snap_drains_stale_frames_and_copies_before_release(fake, script):
    await fake.connect()
    await fake.configure(exposure_us=1000.0, pixel_format="Mono12Packed")
    ia = script["acquirers"][0]
    ia.ready.append(ia._frame(7))  # exposed before the request: must not be returned
    img = await fake.snap(timeout_s=1.0)
    assert img.dtype == np.uint16 and img.shape == (4, 8)
    assert np.all(img == 101)  # the triggered frame, intact although its buffer was zeroed
    assert ia.queued == 2 and not ia.ready  # stale and fresh buffers both went back


async def test_fetch_timeout_and_fault_rebuild_the_acquirer(fake, script):
    await fake.connect()
    await fake.configure(exposure_us=1000.0, pixel_format="Mono12")
    script["fail"] = "timeout"
    with pytest.raises(DeviceTimeoutError, match="software mode"):
        await fake.snap(timeout_s=0.05)
    assert script["destroyed"] == 1 and len(script["acquirers"]) == 2
    rebuilt = script["acquirers"][1].nodes
    assert rebuilt["PixelFormat"].value == "Mono12" and rebuilt["TriggerMode"].value == "On"
    script["fail"] = "gentl"
    with pytest.raises(AcquisitionError, match="link down"):
        await fake.snap(timeout_s=0.05)
    assert script["destroyed"] == 2
    script.pop("fail")
    img = await fake.snap(timeout_s=0.05)  # rebuilt lazily, configured again
    assert len(script["acquirers"]) == 3 and np.all(img == 101)
    await fake.close()
    assert script["reset"] == 1 and script["destroyed"] == 3

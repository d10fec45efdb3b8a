"""A pyusb ``IBackend`` whose only device is the simulated scanner.

pyusb lets ``usb.core.find(backend=...)`` take any object implementing
``usb.backend.IBackend``, so the driver's real ``usb.core`` path (find,
set_configuration, claim_interface, endpoint lookup, bulk reads and writes with
timeouts) runs against this module instead of libusb. It models what matters
to a driver: one configuration, one vendor-specific interface with a bulk OUT
(0x01) and a bulk IN (0x81) endpoint of ``wMaxPacketSize`` 512 (USB 2.0 high
speed); a bulk IN transfer ends at the end of a device frame (a short packet)
or when the buffer is full, and a buffer that is not a whole number of packets
is refused with an overflow error, as libusb does when a packet does not fit.
Unplugging (a disconnect fault, or ``close``) makes every open handle fail with
``ENODEV``; the device enumerates again at once, so a reconnect opens a fresh
session.
"""

from __future__ import annotations

import errno
import threading
import time
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

import usb.backend
import usb.core

from sim.devices._wire import Disconnect, Stall

if TYPE_CHECKING:
    from sim.devices.scanner import ScannerSimulator, _Session

__all__ = ["SimUsbBackend"]

MAX_PACKET = 512
EP_OUT = 0x01
EP_IN = 0x81
_WRITE_CHUNK = 16 * MAX_PACKET  # accept at most this much per bulk OUT call (partial writes)


@dataclass
class _Handle:
    session: _Session
    alive: bool = True
    config: int = 0
    claimed: set[int] = field(default_factory=set)
    rx: bytearray = field(default_factory=bytearray)
    stall_until: float = 0.0


class SimUsbBackend(usb.backend.IBackend):
    """pyusb backend exposing one simulated scanner (see module docstring)."""

    def __init__(self, sim: ScannerSimulator, *, vendor_id: int, product_id: int) -> None:
        super().__init__()
        self.sim = sim
        self.vendor_id = vendor_id
        self.product_id = product_id
        self._cond = threading.Condition()
        self._handles: list[_Handle] = []
        self._strings = {1: "lfinspect", 2: "Laser deflection scanner (simulated)", 3: sim.serial}
        self._dev = SimpleNamespace(name="sim-scanner")
        self.bytes_written = 0  # host → device, for tests of partial bulk writes

    # ------------------------------------------------------------ descriptors

    def enumerate_devices(self) -> list[Any]:
        return [self._dev]

    def get_parent(self, dev: Any) -> None:
        return None

    def get_device_descriptor(self, dev: Any) -> SimpleNamespace:
        return SimpleNamespace(
            bLength=18, bDescriptorType=1, bcdUSB=0x0200, bDeviceClass=0xFF,
            bDeviceSubClass=0, bDeviceProtocol=0, bMaxPacketSize0=64,
            idVendor=self.vendor_id, idProduct=self.product_id, bcdDevice=0x0100,
            iManufacturer=1, iProduct=2, iSerialNumber=3, bNumConfigurations=1,
            address=7, bus=1, port_number=1, port_numbers=(1,), speed=3,
        )

    def get_configuration_descriptor(self, dev: Any, config: int) -> SimpleNamespace:
        if config != 0:
            raise usb.core.USBError("Invalid configuration index", errno=errno.EINVAL)
        return SimpleNamespace(
            bLength=9, bDescriptorType=2, wTotalLength=9 + 9 + 7 + 7, bNumInterfaces=1,
            bConfigurationValue=1, iConfiguration=0, bmAttributes=0x80, bMaxPower=250,
            extra_descriptors=[],
        )

    def get_interface_descriptor(self, dev: Any, intf: int, alt: int, config: int) -> Any:
        if (intf, alt, config) != (0, 0, 0):
            raise usb.core.USBError("Invalid interface", errno=errno.EINVAL)
        return SimpleNamespace(
            bLength=9, bDescriptorType=4, bInterfaceNumber=0, bAlternateSetting=0,
            bNumEndpoints=2, bInterfaceClass=0xFF, bInterfaceSubClass=0,
            bInterfaceProtocol=0, iInterface=0, extra_descriptors=[],
        )

    def get_endpoint_descriptor(self, dev: Any, ep: int, intf: int, alt: int, config: int) -> Any:
        if ep not in (0, 1) or (intf, alt, config) != (0, 0, 0):
            raise usb.core.USBError("Invalid endpoint", errno=errno.EINVAL)
        return SimpleNamespace(
            bLength=7, bDescriptorType=5, bEndpointAddress=(EP_OUT, EP_IN)[ep],
            bmAttributes=0x02, wMaxPacketSize=MAX_PACKET, bInterval=0, bRefresh=0,
            bSynchAddress=0, extra_descriptors=[],
        )

    # ------------------------------------------------------------ handles

    def open_device(self, dev: Any) -> _Handle:
        handle = _Handle(self.sim._session_factory("usb"))
        with self._cond:
            self._handles.append(handle)
        return handle

    def close_device(self, dev_handle: _Handle) -> None:
        with self._cond:
            dev_handle.session.close()
            dev_handle.alive = False
            if dev_handle in self._handles:
                self._handles.remove(dev_handle)
            self._cond.notify_all()

    def _check(self, h: _Handle) -> None:
        if not h.alive:
            raise usb.core.USBError("No such device (it may have been disconnected)",
                                    error_code=-4, errno=errno.ENODEV)

    def set_configuration(self, dev_handle: _Handle, config_value: int) -> None:
        self._check(dev_handle)
        if config_value not in (0, 1):
            raise usb.core.USBError("Invalid configuration", errno=errno.EINVAL)
        dev_handle.config = config_value

    def get_configuration(self, dev_handle: _Handle) -> int:
        self._check(dev_handle)
        return dev_handle.config

    def set_interface_altsetting(self, dev_handle: _Handle, intf: int, altsetting: int) -> None:
        self._check(dev_handle)

    def claim_interface(self, dev_handle: _Handle, intf: int) -> None:
        self._check(dev_handle)
        dev_handle.claimed.add(intf)

    def release_interface(self, dev_handle: _Handle, intf: int) -> None:
        dev_handle.claimed.discard(intf)

    def is_kernel_driver_active(self, dev_handle: _Handle, intf: int) -> bool:
        return False

    def clear_halt(self, dev_handle: _Handle, ep: int) -> None:
        self._check(dev_handle)

    def reset_device(self, dev_handle: _Handle) -> None:
        self._check(dev_handle)

    def ctrl_transfer(self, dev_handle, bmRequestType, bRequest, wValue, wIndex, data, timeout):
        """Only GET_DESCRIPTOR(STRING), which ``usb.util.get_string`` needs for the serial."""
        self._check(dev_handle)
        if bmRequestType == 0x80 and bRequest == 0x06 and wValue >> 8 == 0x03:
            index = wValue & 0xFF
            if index == 0:
                raw = bytes([4, 3, 0x09, 0x04])  # one language: en-US
            elif index in self._strings:
                text = self._strings[index].encode("utf-16-le")
                raw = bytes([2 + len(text), 3]) + text
            else:
                raise usb.core.USBError("Pipe error", error_code=-9, errno=errno.EPIPE)
            n = min(len(raw), len(data))
            memoryview(data).cast("B")[:n] = raw[:n]
            return n
        raise usb.core.USBError("Pipe error", error_code=-9, errno=errno.EPIPE)

    # ------------------------------------------------------------ transfers

    def bulk_write(self, dev_handle: _Handle, ep: int, intf: int, data: Any, timeout: int) -> int:
        if ep != EP_OUT:
            raise usb.core.USBError("Invalid endpoint", errno=errno.EINVAL)
        with self._cond:
            self._check(dev_handle)
            chunk = bytes(memoryview(data).cast("B")[:_WRITE_CHUNK])
            self.bytes_written += len(chunk)
            dev_handle.session.receive(chunk)
            self._cond.notify_all()
        return len(chunk)

    def bulk_read(self, dev_handle: _Handle, ep: int, intf: int, buff: Any, timeout: int) -> int:

        if ep != EP_IN:
            raise usb.core.USBError("Invalid endpoint", errno=errno.EINVAL)
        size = len(buff) * buff.itemsize
        if size % MAX_PACKET:
            raise usb.core.USBError(
                f"Overflow: a {size}-byte buffer is not a multiple of wMaxPacketSize {MAX_PACKET}",
                error_code=-8, errno=errno.EOVERFLOW,
            )
        deadline = time.monotonic() + timeout / 1000.0
        h = dev_handle
        with self._cond:
            while True:
                self._check(h)
                now = time.monotonic()
                if h.rx and now >= h.stall_until:
                    n = min(size, len(h.rx))
                    memoryview(buff).cast("B")[:n] = h.rx[:n]
                    del h.rx[:n]
                    return n
                if now >= h.stall_until:
                    action = h.session.next_action()
                    if isinstance(action, bytes):
                        h.rx += action
                        continue
                    if isinstance(action, Stall):
                        h.stall_until = now + action.seconds
                        continue
                    if isinstance(action, Disconnect):
                        h.alive = False
                        h.session.close()
                        continue
                wait = min(deadline, max(h.stall_until, now + 0.05)) - now
                if now >= deadline:
                    raise usb.core.USBTimeoutError(
                        "Operation timed out", error_code=-7, errno=errno.ETIMEDOUT
                    )
                self._cond.wait(max(wait, 0.001))

    def unplug(self) -> None:
        """Fail every open handle (the cable was pulled)."""
        with self._cond:
            for h in self._handles:
                h.alive = False
                h.session.close()
            self._cond.notify_all()

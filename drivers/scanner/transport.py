"""Byte transports for the scanner: serial through pyserial, USB bulk through pyusb.

Both libraries block, so each transport owns a small private thread pool and
runs every call there with an explicit, short timeout (``poll_s``); the async
side loops until its own deadline. Keeping each blocking call short means
``close()`` can wait for the pool to drain instead of abandoning a thread that
is still inside a read, and no thread outlives the transport.

Serial accepts anything ``serial.serial_for_url`` does: device paths
(``/dev/ttyUSB0``, a pty's slave path) and pyserial URLs such as
``socket://127.0.0.1:5000`` or ``rfc2217://``. USB opens the device by vendor
and product id with ``usb.core.find`` (an ``IBackend`` may be passed, which is
how the simulator's backend plugs in) and reads the bulk IN endpoint in whole
multiples of ``wMaxPacketSize``: a transfer ends early on a short packet, so a
read returns whatever the device had, and the codec reassembles frames across
reads.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Protocol, runtime_checkable
from urllib.parse import parse_qs, urlsplit

from drivers.errors import (
    ConnectionLostError,
    DeviceConfigError,
    DeviceTimeoutError,
    NotConnectedError,
)

__all__ = ["SerialTransport", "Transport", "UsbTransport", "parse_usb_url"]


@runtime_checkable
class Transport(Protocol):
    """What the scanner device needs from a link: open, read, write, close."""

    description: str

    @property
    def is_open(self) -> bool: ...

    async def open(self, timeout_s: float) -> None: ...

    async def read(self, timeout_s: float) -> bytes:
        """Return the bytes that arrived (at least one), or ``b""`` after ``timeout_s``."""
        ...

    async def write(self, data: bytes, timeout_s: float) -> None: ...

    async def close(self) -> None: ...


class _Threaded:
    """Runs blocking calls in a private two-thread pool (one reader, one writer)."""

    def __init__(self, name: str, description: str, poll_s: float) -> None:
        if poll_s <= 0:
            raise ValueError(f"poll_s must be > 0, got {poll_s}")
        self.name = name
        self.description = description
        self.poll_s = poll_s
        self._pool: ThreadPoolExecutor | None = None

    def _start_pool(self) -> None:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix=f"{self.name}-io")

    async def _call(self, fn: Any, *args: Any) -> Any:
        if self._pool is None:
            raise NotConnectedError(
                f"{self.description} is not open", device=self.name, hint="call connect() first"
            )
        return await asyncio.get_running_loop().run_in_executor(self._pool, fn, *args)

    async def _open_in_pool(self, fn: Any, timeout_s: float, *, hint: str) -> Any:
        """Run the blocking ``fn`` that opens the link; NotConnectedError after ``timeout_s``."""
        self._start_pool()
        try:
            return await asyncio.wait_for(self._call(fn), timeout_s)
        except BaseException as exc:
            await self._drain_pool()
            if isinstance(exc, TimeoutError):
                raise NotConnectedError(
                    f"opening {self.description} took longer than {timeout_s} s",
                    device=self.name,
                    hint=hint,
                ) from exc
            raise

    async def _drain_pool(self) -> None:
        pool, self._pool = self._pool, None
        if pool is not None:
            # Every call in the pool ends within poll_s, so this wait is bounded.
            await asyncio.get_running_loop().run_in_executor(None, pool.shutdown, True)

    def _read_blocking(self, timeout_s: float) -> bytes:
        """One blocking read of at most ``min(timeout_s, poll_s)``; ``b""`` when nothing came."""
        raise NotImplementedError

    async def read(self, timeout_s: float) -> bytes:
        # Blocking reads of at most poll_s each, so close() never waits long on the pool.
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            data = await self._call(self._read_blocking, max(0.0, deadline - loop.time()))
            if data or loop.time() >= deadline:
                return data

    def _lost(self, exc: BaseException) -> ConnectionLostError:
        return ConnectionLostError(
            f"link {self.description} failed: {exc}",
            device=self.name,
            hint="check the cable or that the scanner is powered, then reconnect",
        )


class SerialTransport(_Threaded):
    """A pyserial port or URL (``/dev/tty…``, ``socket://host:port``, ``rfc2217://…``).

    Parameters
    ----------
    url : str
        Device path or pyserial URL.
    baudrate : int
        Line rate for real UARTs (ignored by ``socket://``).
    name : str
        Device name used in errors.
    poll_s : float
        Longest single blocking read; bounds how long ``close`` can wait.
    chunk_bytes : int
        Most bytes taken per read.
    """

    def __init__(
        self,
        url: str,
        *,
        baudrate: int = 3_000_000,
        name: str = "scanner",
        poll_s: float = 0.1,
        chunk_bytes: int = 1 << 18,
    ) -> None:
        super().__init__(name, f"serial {url}", poll_s)
        self.url = url
        self.baudrate = baudrate
        self.chunk_bytes = chunk_bytes
        self._serial: Any = None
        self._real_in_waiting = False

    @property
    def is_open(self) -> bool:
        return self._serial is not None and self._pool is not None

    async def open(self, timeout_s: float) -> None:
        import serial  # pyserial; imported here so `import drivers` stays light

        if self.is_open:
            return

        def _open() -> Any:
            port = serial.serial_for_url(
                self.url,
                baudrate=self.baudrate,
                timeout=self.poll_s,
                write_timeout=max(timeout_s, self.poll_s),
                do_not_open=True,
            )
            port.open()
            # A POSIX tty reports the exact byte count waiting (TIOCINQ); URL handlers don't.
            self._real_in_waiting = type(port).__module__ == "serial.serialposix"
            return port

        try:
            self._serial = await self._open_in_pool(
                _open, timeout_s, hint="check the address and that the scanner is powered"
            )
        except (OSError, ValueError, serial.SerialException) as exc:
            raise NotConnectedError(
                f"cannot open {self.description}: {exc}",
                device=self.name,
                hint="check the device path or URL, permissions (dialout group) and power",
            ) from exc

    def _read_blocking(self, timeout_s: float) -> bytes:
        import serial

        port = self._serial
        if port is None:
            raise self._lost(RuntimeError("port closed"))
        try:
            wait = min(timeout_s, self.poll_s)
            if port.timeout != wait:
                port.timeout = wait
            first = port.read(1)
            if not first:
                return b""
            # Something arrived: take whatever else is already there without waiting.
            if self._real_in_waiting:
                n = min(port.in_waiting, self.chunk_bytes - 1)
                return first + port.read(n) if n else first
            # socket:// and friends report only "some" bytes waiting: read non-blocking.
            port.timeout = 0
            return first + port.read(self.chunk_bytes - 1)
        except (serial.SerialException, OSError) as exc:
            raise self._lost(exc) from exc

    def _write_blocking(self, data: bytes) -> None:
        import serial

        port = self._serial
        if port is None:
            raise self._lost(RuntimeError("port closed"))
        try:
            port.write(data)
            port.flush()
        except serial.SerialTimeoutException as exc:
            raise DeviceTimeoutError(
                f"writing {len(data)} bytes to {self.description} timed out",
                device=self.name,
                hint="the scanner is not reading its input; power-cycle it",
            ) from exc
        except (serial.SerialException, OSError) as exc:
            raise self._lost(exc) from exc

    async def write(self, data: bytes, timeout_s: float) -> None:
        await self._call(self._write_blocking, data)

    @staticmethod
    def _close_port(port: Any) -> None:
        # pyserial's socket:// close() skips socket.close() when shutdown() fails on an
        # already-dropped connection, leaking the fd; close the socket ourselves too.
        # It also sleeps 0.3 s, which is why this runs in a thread.
        sock = getattr(port, "_socket", None)
        with contextlib.suppress(Exception):
            port.close()
        if sock is not None:
            with contextlib.suppress(Exception):
                sock.close()

    async def close(self) -> None:
        port, self._serial = self._serial, None
        await self._drain_pool()
        if port is not None:
            await asyncio.get_running_loop().run_in_executor(None, self._close_port, port)


def parse_usb_url(url: str) -> dict[str, Any]:
    """Parse ``usb://VID:PID[?serial=S&interface=I]`` (hex ids) into ``usb.core.find`` keys."""
    parts = urlsplit(url)
    if parts.scheme != "usb":
        raise DeviceConfigError(
            f"{url!r} is not a usb:// URL", device="scanner", hint="use usb://VID:PID, e.g. usb://1209:4c44"
        )
    ids = (parts.netloc or parts.path.lstrip("/")).split(":")
    try:
        vid, pid = (int(x, 16) for x in ids)
    except ValueError as exc:
        raise DeviceConfigError(
            f"cannot read vendor:product ids from {url!r}",
            device="scanner",
            hint="use usb://VID:PID with hexadecimal ids, e.g. usb://1209:4c44",
        ) from exc
    query = {k: v[-1] for k, v in parse_qs(parts.query).items()}
    out: dict[str, Any] = {"idVendor": vid, "idProduct": pid}
    if "serial" in query:
        out["serial_number"] = query["serial"]
    out["interface"] = int(query.get("interface", "0"))
    return out


class UsbTransport(_Threaded):
    """USB bulk IN/OUT endpoints of one interface, through pyusb.

    Parameters
    ----------
    url : str
        ``usb://VID:PID[?serial=S&interface=I]``.
    backend : usb.backend.IBackend, optional
        pyusb backend (default: pyusb's choice, normally libusb1).
    name : str
        Device name used in errors.
    poll_s : float
        Longest single blocking transfer.
    packets_per_read : int
        Each read asks for this many ``wMaxPacketSize`` packets.
    """

    def __init__(
        self,
        url: str,
        *,
        backend: Any = None,
        name: str = "scanner",
        poll_s: float = 0.1,
        packets_per_read: int = 128,
    ) -> None:
        super().__init__(name, f"USB {url}", poll_s)
        self.url = url
        self.match = parse_usb_url(url)
        self.backend = backend
        self.packets_per_read = packets_per_read
        self._dev: Any = None
        self._ep_in: Any = None
        self._ep_out: Any = None
        self.read_size = 0

    @property
    def is_open(self) -> bool:
        return self._dev is not None and self._pool is not None

    def _open_blocking(self) -> None:
        import usb.core
        import usb.util

        match = dict(self.match)
        interface = match.pop("interface")
        serial_number = match.pop("serial_number", None)
        try:
            devices = list(usb.core.find(find_all=True, backend=self.backend, **match))
        except usb.core.NoBackendError as exc:
            raise NotConnectedError(
                f"no USB backend to open {self.description}",
                device=self.name,
                hint="install libusb-1.0 (apt install libusb-1.0-0)",
            ) from exc
        if serial_number is not None:
            devices = [d for d in devices if _usb_serial(d) == serial_number]
        if not devices:
            raise NotConnectedError(
                f"no USB device {self.match['idVendor']:04x}:{self.match['idProduct']:04x} found",
                device=self.name,
                hint="check the cable, power and udev permissions",
            )
        dev = devices[0]
        try:
            dev.set_configuration()
            intf = dev.get_active_configuration()[(interface, 0)]
            usb.util.claim_interface(dev, intf)
            ep_in = usb.util.find_descriptor(
                intf,
                custom_match=lambda e: usb.util.endpoint_direction(e.bEndpointAddress)
                == usb.util.ENDPOINT_IN
                and usb.util.endpoint_type(e.bmAttributes) == usb.util.ENDPOINT_TYPE_BULK,
            )
            ep_out = usb.util.find_descriptor(
                intf,
                custom_match=lambda e: usb.util.endpoint_direction(e.bEndpointAddress)
                == usb.util.ENDPOINT_OUT
                and usb.util.endpoint_type(e.bmAttributes) == usb.util.ENDPOINT_TYPE_BULK,
            )
        except usb.core.USBError as exc:
            usb.util.dispose_resources(dev)
            raise NotConnectedError(
                f"cannot claim {self.description}: {exc}",
                device=self.name,
                hint="another program may hold the device; check udev permissions",
            ) from exc
        if ep_in is None or ep_out is None:
            usb.util.dispose_resources(dev)
            raise NotConnectedError(
                f"{self.description} interface {interface} has no bulk IN and OUT endpoint pair",
                device=self.name,
                hint="this is not a deflection scanner, or the interface number is wrong",
            )
        self._dev, self._ep_in, self._ep_out = dev, ep_in, ep_out
        self.read_size = int(ep_in.wMaxPacketSize) * self.packets_per_read

    async def open(self, timeout_s: float) -> None:
        if not self.is_open:
            await self._open_in_pool(self._open_blocking, timeout_s, hint="replug the scanner")

    def _read_blocking(self, timeout_s: float) -> bytes:
        import usb.core

        ep = self._ep_in
        if ep is None:
            raise self._lost(RuntimeError("device closed"))
        timeout_ms = max(1, int(1000 * min(timeout_s, self.poll_s)))
        try:
            # A multiple of wMaxPacketSize, so a full packet never overflows the buffer.
            return bytes(ep.read(self.read_size, timeout_ms))
        except usb.core.USBTimeoutError:
            return b""
        except usb.core.USBError as exc:
            if exc.errno == errno.ETIMEDOUT:
                return b""
            raise self._lost(exc) from exc

    def _write_blocking(self, data: bytes, timeout_s: float) -> None:
        import usb.core

        ep = self._ep_out
        if ep is None:
            raise self._lost(RuntimeError("device closed"))
        view = memoryview(data)
        timeout_ms = max(1, int(1000 * timeout_s))
        try:
            while view:
                n = ep.write(view, timeout_ms)  # a bulk write may take only part
                view = view[n:]
        except usb.core.USBTimeoutError as exc:
            raise DeviceTimeoutError(
                f"USB write of {len(data)} bytes to {self.description} timed out "
                f"after {timeout_s} s",
                device=self.name,
                hint="the scanner is not reading its endpoint; replug it",
            ) from exc
        except usb.core.USBError as exc:
            raise self._lost(exc) from exc

    async def write(self, data: bytes, timeout_s: float) -> None:
        await self._call(self._write_blocking, data, timeout_s)

    async def close(self) -> None:
        import usb.util

        dev = self._dev
        self._dev = self._ep_in = self._ep_out = None
        await self._drain_pool()
        if dev is not None:
            with contextlib.suppress(Exception):
                usb.util.dispose_resources(dev)


def _usb_serial(dev: Any) -> str | None:
    try:
        return dev.serial_number
    except Exception:  # a device without string descriptors or permissions
        return None

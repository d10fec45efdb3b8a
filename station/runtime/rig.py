"""The rig: the devices and the part handling (fixture) of one station.

:class:`Rig` builds the drivers (from the settings on a line, from the simulator bench in
simulator mode), connects them at start-up (in the background while the kernels warm up,
``/ready`` answering 503 meanwhile), reconnects the faulted ones on a reset, makes them
safe (scan stopped, laser off, displays dark) and closes them. It records device faults
(a condition, the Error state, a ``ConditionRaised`` event) and holds the one lock that
gives a caller the devices to itself (an acquisition, a teach, a calibration).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from drivers.base import DeviceSet, DevicesNotConnectedError
from drivers.errors import StationError
from pipeline import cancel
from station.errors import InvalidRequestError
from station.fixtures import Fixture, LineFixture, SimFixture
from station.inspection import budget
from station.inspection.methods import MethodContext, get_method
from station.inspection.recipes import Recipe
from station.runtime.metrics import Metrics
from station.settings import Settings
from station.state import Condition, State, StateMachine
from station.store import Store

__all__ = ["DEVICE_KINDS", "Rig"]

log = logging.getLogger("station")

#: The device kinds of the station and the names operators know them by.
DEVICE_KINDS = {"scanner": "Laser scanner", "psd": "PSD", "camera": "Camera",
                "lfg": "Light-field generator"}


class Rig:
    """Devices, fixture, readiness and the devices' lock (see the module docstring)."""

    def __init__(self, settings: Settings, sm: StateMachine, store: Store, metrics: Metrics,
                 publish: Callable[..., None], *, devices: dict[str, Any] | None = None,
                 bench: Any = None, fixture: Fixture | None = None) -> None:
        self.settings, self.sm, self.store, self.metrics = settings, sm, store, metrics
        self._publish = publish
        self.devices = DeviceSet(devices or {})
        self._given_devices = devices is not None
        self.fixture: Fixture = fixture or self._default_fixture(bench)
        self.lock = asyncio.Lock()
        #: Called after a device fault is recorded (continuous mode stops).
        self.on_fault: list[Callable[[], None]] = []
        self.ready = False
        self.ready_reason = "starting"
        #: True while the kernels warm up in the background (``/ready``: 503 warming).
        self.warming = False
        self._bring_up_task: asyncio.Task | None = None
        self._stop_token = threading.Event()  # start-up work (the bench's first render)

    def _default_fixture(self, bench: Any) -> Fixture:
        s = self.settings
        if bench:
            return SimFixture(bench, require_parts=True)
        if s.mode == "simulator" and not self._given_devices:
            from sim.bench import SimBench
            from sim.process import ProcessBench

            # process: the wired simulators in a child process (sim/process.py).
            bench_cls = ProcessBench if s.simulator.process else SimBench
            bench = bench_cls(scenes_dir=s.scenes_dir, seed=s.simulator.seed,
                              devices=s.simulator.devices,
                              scanner_transport=s.simulator.scanner_transport)
            bench.names_only = True  # scenes from the API: names in scenes_dir, never paths
            return SimFixture(bench, own=True, require_parts=True,
                              on_start=lambda b: _arm_sim_faults(b, s.simulator.faults))
        return LineFixture(publish=lambda type_, **data: self._publish(type_, **data))

    @property
    def bench(self) -> Any:
        """The simulator bench (tests, the evaluation), ``None`` on a line. Production
        code goes through :attr:`fixture`."""
        return getattr(self.fixture, "bench", None)

    def readiness(self) -> dict[str, Any]:
        """``/ready``: ready or not, why, the state (and ``warming`` while warming up)."""
        body: dict[str, Any] = {"ready": self.ready, "reason": self.ready_reason,
                                "state": self.sm.state.value}
        if self.warming:
            body["warming"] = True
        return body

    def exclusive(self) -> contextlib.AbstractAsyncContextManager[Any]:
        """``async with rig.exclusive():`` — the devices, with no acquisition or teaching
        running meanwhile."""
        return self.lock

    def context(self, taught: dict[str, Any] | None = None) -> MethodContext:
        return MethodContext(devices=self.devices, fixture=self.fixture, settings=self.settings,
                             taught=dict(taught or {}))

    # ------------------------------------------------------------------ bring-up
    async def start(self, *, warm: bool, then: Callable[[], None]) -> None:
        """Connect the devices, call ``then`` (the station starts its loops), warm the
        kernels. With ``warm`` in the background (``/ready`` says what it waits for)."""
        if warm:
            # Open the port now: devices connect and kernels warm up in the background
            # (minutes on a first start), while /ready answers 503 {"warming": true}.
            self.warming = True
            self.ready_reason = "connecting devices"
            self._bring_up_task = asyncio.create_task(self._bring_up(True, then),
                                                      name="station:bring-up")
        else:
            await self._bring_up(False, then)

    async def _bring_up(self, warm: bool, then: Callable[[], None]) -> None:
        try:
            with cancel.bound(self._stop_token):
                await self._connect()
                then()
                if warm:
                    self.ready_reason = "warming kernels"
                    await _in_daemon_thread(_warm_kernels)
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            if not warm:
                raise
            log.exception("station start failed")
            self.warming = False
            self.ready_reason = f"start failed: {exc}"
            self.sm.conditions.append(Condition("start_failed", str(exc), None))
            self.sm.to(State.ERROR, f"start failed: {exc}")
            return
        self.warming = False
        self.ready, self.ready_reason = True, "ready"

    async def _connect(self) -> None:
        s = self.settings
        self.ready_reason = "connecting devices"
        if not self._given_devices:
            # The simulator starts with its part in place (the simulated camera reports
            # its size from it); a line has its part handling already running.
            await self.fixture.start(s.simulator.scene if s.mode == "simulator" else None)
            made = self.fixture.make_devices()
            self.devices = DeviceSet(_hardware_drivers(s)) if made is None else made
        try:
            await self.devices.connect_all(timeout_s=s.devices.connect_timeout_s)
        except DevicesNotConnectedError as failed:
            for kind, exc in failed.errors.items():
                code = getattr(exc, "code", "not_connected")
                self.sm.conditions.append(Condition(code, str(exc), kind))
                self.store.raise_condition(code, str(exc), kind)

    async def reconnect_faulted(self) -> list[tuple[str, BaseException]]:
        """Reconnect the devices an active condition names (every device after a halt) and
        clear their conditions; returns those that still fail, by kind."""
        faulted = {c.device for c in self.sm.conditions
                   if c.device is not None and c.device in self.devices}
        if self.sm.state is State.HALTED:
            faulted = set(self.devices)
        still: list[tuple[str, BaseException]] = []
        try:
            await self.devices.connect_all(timeout_s=self.settings.devices.connect_timeout_s,
                                           kinds=sorted(faulted), reconnect=True)
        except DevicesNotConnectedError as failed:
            still = sorted(failed.errors.items())
        for kind in faulted - {k for k, _ in still}:
            self.sm.clear(kind)
            await asyncio.to_thread(self.store.clear_conditions, kind)
        # Conditions without a device (station-level) are acknowledged by the reset itself.
        self.sm.conditions = [c for c in self.sm.conditions if c.device in self.devices]
        return still

    # ------------------------------------------------------------------ safety and faults
    async def make_safe(self, method_name: str | None = None) -> None:
        """Stop the devices of ``method_name`` (default: all) — scan stopped, laser off;
        never raises."""
        if method_name is None:
            await self.devices.make_safe_all()
            return
        kinds = set(get_method(method_name).devices)
        await asyncio.gather(*(d.stop(success=False) for k, d in self.devices.items()
                               if k in kinds), return_exceptions=True)

    def fault(self, exc: StationError, job_id: str | None = None) -> None:
        """Record a device fault: counted, a stored condition, the Error state, an event."""
        device = exc.device or "station"
        self.metrics.count_device_error(device, exc.code)
        self.store.raise_condition(exc.code, str(exc), device, job_id)
        for hook in self.on_fault:
            hook()
        self.sm.fault(exc.code, str(exc), device)
        self._publish("ConditionRaised", code=exc.code, text=str(exc), device=device)

    def interrupt(self) -> None:
        """Work of the start-up in threads ends at its next check (the bench's renders)."""
        self._stop_token.set()

    async def stop_bring_up(self) -> None:
        """Not ready any more; a start-up still running ends now."""
        self.ready, self.ready_reason = False, "stopping"
        if self._bring_up_task is not None:
            self._bring_up_task.cancel()
            await asyncio.gather(self._bring_up_task, return_exceptions=True)

    async def close(self) -> None:
        """Laser off and displays dark first, whatever else fails afterwards."""
        await self.devices.make_safe_all()
        await self.devices.close_all()
        await self.fixture.close()

    def check_budget(self, recipe: Recipe, what: str) -> None:
        """Refuse work whose memory estimate exceeds ``jobs.memory_budget_mb`` (422)."""
        simulated = self.fixture.name == "simulator"
        budget.check(recipe, self.settings.jobs.memory_budget_mb, what,
                     scene=self.fixture.current_part() if simulated else None,
                     devices=self.devices, simulated=simulated)

    # ------------------------------------------------------------------ part and status
    def place_part(self, scene: Any) -> dict[str, Any]:
        info = self._place(scene)
        self._publish("PartPlaced", scene=info.get("name"))
        return info

    async def place_part_async(self, scene: Any) -> dict[str, Any]:
        """:meth:`place_part` with the scene's validation in a worker thread: an inline
        scene of the allowed size still takes milliseconds, which the event loop (PLC
        heartbeat, OPC UA, SSE) must not wait for."""
        info = await asyncio.to_thread(self._place, scene)
        self._publish("PartPlaced", scene=info.get("name"))
        return info

    def _place(self, scene: Any) -> dict[str, Any]:
        if self.fixture.name == "simulator":
            try:
                if isinstance(scene, str):  # a name in scenes_dir, never a path (issue 14)
                    from sim.scene import scene_file

                    folder = getattr(self.bench, "scenes_dir", None) or self.settings.scenes_dir
                    scene_file(scene.partition("#")[0], folder)
                elif not isinstance(scene, dict):
                    raise TypeError(f"a scene is a name or an inline mapping, got "
                                    f"{type(scene).__name__}")
            except (ValueError, TypeError) as exc:
                raise InvalidRequestError(f"invalid scene: {exc}", device="sim") from exc
        return self.fixture.place(scene)  # NotFoundError on a line, 422 for a bad scene

    def status(self) -> dict[str, Any]:
        """Every device kind: ``fault`` (an active condition names it), ``connected`` (the
        driver holds the device's identity from its last connect), ``disconnected``, or
        ``absent`` (not part of this station)."""
        faults: dict[str, list[dict]] = {}
        for c in self.sm.conditions:
            faults.setdefault(c.device or "station", []).append(c.to_dict())
        items = []
        for kind in [*DEVICE_KINDS, *sorted(set(self.devices) - set(DEVICE_KINDS))]:
            dev = self.devices.get(kind)
            info = _info(getattr(dev, "info", None)) if dev is not None else None
            if dev is None:
                status = "absent"
            elif kind in faults:
                status = "fault"
            elif info is not None:
                status = "connected"
            else:
                status = "disconnected"
            items.append({"kind": kind, "label": DEVICE_KINDS.get(kind, kind),
                          "status": status,
                          "driver": type(dev).__name__ if dev is not None else None,
                          "info": info, "conditions": faults.get(kind, [])})
        return {"items": items, "mode": self.settings.mode,
                "station_conditions": faults.get("station", [])}


def _info(info: Any) -> dict[str, Any] | None:
    if info is None:
        return None
    if dataclasses.is_dataclass(info) and not isinstance(info, type):
        raw = dataclasses.asdict(info)
    elif hasattr(info, "_asdict"):
        raw = info._asdict()
    else:
        return {"text": str(info)}
    return {k: _jsonable(v) for k, v in raw.items()}


def _jsonable(v: Any) -> Any:
    if isinstance(v, str | int | bool) or v is None:
        return v
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    return str(v)


def _hardware_drivers(s: Settings) -> dict[str, Any]:
    devices: dict[str, Any] = {}
    d = s.devices
    if d.scanner is not None:
        from drivers.scanner import ScannerDevice

        devices["scanner"] = ScannerDevice.from_url(d.scanner.url,
                                                    line_timeout_s=d.scanner.line_timeout_s)
    if d.psd is not None:
        from drivers.psd import PsdDevice

        if d.psd.host:
            devices["psd"] = PsdDevice.tcp(d.psd.host, d.psd.port, unit=d.psd.unit,
                                           connections=d.psd.connections, window=d.psd.window,
                                           data_format=d.psd.data_format)
        else:
            devices["psd"] = PsdDevice.rtu(str(d.psd.serial_port), d.psd.baudrate,
                                           unit=d.psd.unit)
    if d.lfg is not None:
        from drivers.lfg import LfgClient

        devices["lfg"] = LfgClient(d.lfg.host, d.lfg.port)
    if d.light is not None:
        from drivers.light import LightController

        devices["light"] = LightController(d.light.host, d.light.port)
    if d.camera is not None:
        from drivers.camera import GenICamCamera

        devices["camera"] = GenICamCamera(cti=d.camera.cti, serial=d.camera.serial)
    return devices


async def _in_daemon_thread(fn: Callable[[], Any]) -> Any:
    """Run ``fn`` in a daemon thread: unlike ``asyncio.to_thread`` (whose threads the
    interpreter waits for at exit), a stop never waits for it (kernel compilation
    cannot be interrupted)."""
    loop = asyncio.get_running_loop()
    fut: asyncio.Future = loop.create_future()

    def settle(result: Any, exc: BaseException | None) -> None:
        if fut.done():
            return
        if exc is not None:
            fut.set_exception(exc)
        else:
            fut.set_result(result)

    def run() -> None:
        result, error = None, None
        try:
            result = fn()
        except BaseException as exc:  # handed to the awaiting task
            error = exc
        with contextlib.suppress(RuntimeError):  # the loop closed meanwhile
            loop.call_soon_threadsafe(settle, result, error)

    threading.Thread(target=run, name="station:warm-up", daemon=True).start()
    return await fut


def _arm_sim_faults(bench: Any, faults: Any) -> None:
    """Seeded random scanner faults in simulator mode (``simulator.faults``; soak runs)."""
    scanner_sim = getattr(bench, "scanner_sim", None)
    if faults.rate > 0 and scanner_sim is not None:
        from sim.chaos import arm_random_scanner_faults

        arm_random_scanner_faults(scanner_sim, rate=faults.rate, kinds=faults.kinds,
                                  seed=faults.seed)
    elif faults.rate > 0 and hasattr(bench, "arm_random_scanner_faults"):  # ProcessBench
        bench.arm_random_scanner_faults(rate=faults.rate, kinds=tuple(faults.kinds),
                                        seed=faults.seed)


def _warm_kernels() -> None:
    """Compile (or load from cache) the numba kernels once, so the first part is not slow."""
    rng = np.random.default_rng(0)
    a = rng.random((6, 6, 3, 3), dtype=np.float32)
    with contextlib.suppress(ImportError):
        from pipeline.gradient import deflection_gradient

        for d in ("cmd", "emd", "euclidean"):
            deflection_gradient(a, distance=d)
    with contextlib.suppress(ImportError):
        from pipeline.psd import jacobian_frobenius

        jacobian_frobenius(rng.random((6, 6, 2), dtype=np.float32))

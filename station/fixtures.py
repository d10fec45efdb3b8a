"""The part handling in front of the devices, as one contract: the :class:`Fixture`.

A method needs three things from whatever holds the part: a part presented (a teach
part, the part a job was triggered for), the optics prepared for the method (the
scanner's field and bins, the emitter behind the part), and what display geometry to
expect. In simulator mode the bench does all three (:class:`SimFixture` around
:class:`sim.bench.SimBench`); on a line the operator or the PLC presents parts and
the optics are fixed hardware (:class:`LineFixture`). Methods and the station call
the fixture and never ask which one they have.

Design choice: the simulator's bench is adapted here, in the station layer, rather
than made to import a station protocol (``sim`` must not import ``station``); the
protocol is structural, so a PLC-driven fixture elsewhere (``station/line/plc/``) only has
to provide the same members.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import Any, NamedTuple, Protocol, runtime_checkable

from drivers.base import DeviceSet
from station.errors import InvalidRequestError, NotFoundError, TeachError

__all__ = ["ExpectedDisplay", "Fixture", "LineFixture", "SimFixture", "fixture_for"]

_log = logging.getLogger(__name__)


class ExpectedDisplay(NamedTuple):
    """The display geometry the fixture's emitter has: ``shape`` (V, U) and who says so."""

    shape: tuple[int, int]
    source: str


@runtime_checkable
class Fixture(Protocol):
    """Presents parts to the devices and sets up the optics around them."""

    #: ``"simulator"`` or ``"line"`` (logs, the system answer).
    name: str

    async def start(self, part: Any | None = None) -> None:
        """Get ready (start simulators, with ``part`` in place when given); idempotent."""
        ...

    async def close(self) -> None:
        """Release what ``start`` took. Never raises."""
        ...

    def make_devices(self) -> DeviceSet | None:
        """Unconnected drivers for the fixture's own devices, or ``None`` (the settings
        name the hardware)."""
        ...

    def describe(self) -> dict[str, Any] | None:
        """The simulated part and setup (the ``simulator`` field of ``GET /system``);
        ``None`` on a line."""
        ...

    def current_part(self) -> Any:
        """A token of the part in place now (kept with a job), ``None`` when unknown."""
        ...

    async def present(self, part: Any | None, what: str) -> None:
        """Have a teach part in place: ``part`` names it in simulator mode; on a line the
        operator (or the PLC) is asked for ``what`` and this returns once confirmed."""
        ...

    def confirm_part(self) -> None:
        """The operator or PLC confirms the requested part is in place."""
        ...

    async def load(self, part: Any | None) -> None:
        """Before a job's acquisition: put back the part the job was triggered with
        (``current_part()`` then); nothing to do on a line, the part is on it."""
        ...

    def place(self, scene: Any) -> dict[str, Any]:
        """Place a part by request (``PUT /api/v1/sim/part``); ``NotFoundError`` on a line."""
        ...

    async def prepare_scanner(
        self, lines: int, points: int, **setup: Any
    ) -> tuple[int, int] | None:
        """Set the optics for a scan; returns the (J, K) bins the scanner must report
        afterwards, or ``None`` when the optics are fixed hardware."""
        ...

    async def prepare_camera(self, emitter: str) -> None:
        """Put ``emitter`` (``"area"``, ``"collimated"``, ``"lfg"``, ...) behind the part."""
        ...

    def expected_display(self) -> ExpectedDisplay | None:
        """The display the current emitter has (the generator must report it), or ``None``."""
        ...


class LineFixture:
    """Parts on a real line: the operator (``POST /api/v1/recipes/{id}/continue``) or the
    PLC presents teach parts; the optics are the installed hardware.

    Parameters
    ----------
    publish : callable, optional
        ``publish(event_type, **data)``: announces ``TeachPartRequested``, and
        ``present`` waits for :meth:`confirm_part`. Without it nobody can be asked and
        ``present`` returns at once (the caller put the part in place: scripts, tests).
    """

    name = "line"

    def __init__(self, publish: Callable[..., Any] | None = None) -> None:
        self._publish = publish
        self._presented = asyncio.Event()

    async def start(self, part: Any | None = None) -> None:
        return None

    async def close(self) -> None:
        return None

    def make_devices(self) -> DeviceSet | None:
        return None

    def describe(self) -> dict[str, Any] | None:
        return None

    def current_part(self) -> Any:
        return None

    async def present(self, part: Any | None, what: str) -> None:
        if self._publish is None:
            return  # nobody to ask: the caller has put the part in place
        self._presented.clear()
        self._publish("TeachPartRequested", what=what)
        # Waits for the person (or PLC) at the line: ends with confirm_part() or the
        # station's stop, which cancels the teach task.
        await self._presented.wait()

    def confirm_part(self) -> None:
        self._presented.set()

    async def load(self, part: Any | None) -> None:
        return None

    def place(self, scene: Any) -> dict[str, Any]:
        raise NotFoundError("no simulator in hardware mode", device="sim",
                            hint="PUT /api/v1/sim/part exists only in simulator mode")

    async def prepare_scanner(
        self, lines: int, points: int, **setup: Any
    ) -> tuple[int, int] | None:
        return None

    async def prepare_camera(self, emitter: str) -> None:
        return None

    def expected_display(self) -> ExpectedDisplay | None:
        return None


class SimFixture:
    """The simulator bench as the fixture: it places scenes and renders the optics.

    Parameters
    ----------
    bench : sim.bench.SimBench
    own : bool
        ``close`` stops the bench (the station created it).
    require_parts : bool
        ``present(None, ...)`` is an error (the daemon: a recipe must name its teach
        scenes); otherwise the part in place is used.
    on_start : callable, optional
        ``on_start(bench)`` right after ``start`` started the bench (arming the
        simulator's seeded faults for soak runs).
    """

    name = "simulator"

    def __init__(self, bench: Any, *, own: bool = False, require_parts: bool = False,
                 on_start: Callable[[Any], None] | None = None) -> None:
        self.bench = bench
        self.own = own
        self.require_parts = require_parts
        self.on_start = on_start

    async def start(self, part: Any | None = None) -> None:
        if not self.bench.running:
            await self.bench.start()
            if self.on_start is not None:
                self.on_start(self.bench)
        if part is not None:
            self.bench.place_part(part)
            await self.bench.prime()

    async def close(self) -> None:
        if self.own:
            try:
                await self.bench.stop()
            except Exception:  # shutting down: log, let the rest of the stop run
                _log.exception("stopping the simulator bench failed")

    def make_devices(self) -> DeviceSet | None:
        return DeviceSet(self.bench.make_drivers())

    def describe(self) -> dict[str, Any] | None:
        return self.bench.describe()

    def current_part(self) -> Any:
        return self.bench.current_scene

    async def present(self, part: Any | None, what: str) -> None:
        if part is None:
            if self.require_parts:
                raise TeachError(f"no simulated scene given for the {what}", device="recipes",
                                 hint="set teach.reference / teach.parts in the recipe")
            return
        self.bench.place_part(part)

    def confirm_part(self) -> None:
        return None

    async def load(self, part: Any | None) -> None:
        if part is not None:
            self.bench.place_part(part)

    def place(self, scene: Any) -> dict[str, Any]:
        try:
            return self.bench.place_part(scene)
        except (ValueError, FileNotFoundError, TypeError) as exc:
            raise InvalidRequestError(f"invalid scene: {exc}", device="sim") from exc

    async def prepare_scanner(
        self, lines: int, points: int, **setup: Any
    ) -> tuple[int, int] | None:
        render = await self.bench.prepare_scanner(lines, points, **setup)
        return int(render.angular[0]), int(render.angular[1])

    async def prepare_camera(self, emitter: str) -> None:
        await self.bench.prepare_camera(emitter)

    def expected_display(self) -> ExpectedDisplay | None:
        render = self.bench.camera_render
        if render is None or tuple(render.emitter_shape) == (1, 1):
            return None  # a single-source emitter: no display to match
        shape = (int(render.emitter_shape[0]), int(render.emitter_shape[1]))
        return ExpectedDisplay(shape, f"simulated {render.emitter_kind!r} emitter")


def fixture_for(bench: Any = None, **kwargs: Any) -> Fixture:
    """:class:`SimFixture` around ``bench`` when one is given, else a :class:`LineFixture`.

    ``kwargs`` go to the chosen class (``own``/``require_parts``, or ``publish``).
    """
    if bench:
        return SimFixture(bench, **{k: v for k, v in kwargs.items() if k != "publish"})
    return LineFixture(publish=kwargs.get("publish"))

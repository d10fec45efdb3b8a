"""The part-handling contract (station/fixtures.py): the simulator bench and the line
implement one Fixture, and production code in station/ never asks which it has."""

from __future__ import annotations

import asyncio
import re
from pathlib import Path

import pytest

from station.errors import NotFoundError, TeachError
from station.fixtures import Fixture, LineFixture, SimFixture, fixture_for
from station.inspection.methods import MethodContext

STATION = Path(__file__).resolve().parents[2] / "station"


class _Bench:
    """The SimBench members the fixture uses, recorded."""

    running = False
    current_scene = None
    camera_render = None

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    async def start(self) -> None:
        self.calls.append(("start",))
        self.running = True

    async def stop(self) -> None:
        self.calls.append(("stop",))

    async def prime(self) -> None:
        self.calls.append(("prime",))

    def place_part(self, scene):
        if scene == "broken":
            raise ValueError("scene 'broken': no such file")
        self.calls.append(("place", scene))
        self.current_scene = scene
        return {"name": scene}

    def describe(self):
        return {"name": self.current_scene}

    def make_drivers(self):
        return {}

    async def prepare_scanner(self, lines, points, **setup):
        self.calls.append(("scanner", lines, points, setup))
        return type("R", (), {"angular": (5, 7)})()

    async def prepare_camera(self, emitter):
        self.calls.append(("camera", emitter))


def test_both_fixtures_keep_the_contract():
    assert isinstance(SimFixture(_Bench()), Fixture)
    assert isinstance(LineFixture(), Fixture)
    assert isinstance(fixture_for(None), LineFixture)
    assert isinstance(fixture_for(_Bench()), SimFixture)


async def test_the_line_asks_for_a_teach_part_and_waits_for_the_confirmation():
    events = []
    line = LineFixture(publish=lambda type_, **data: events.append((type_, data)))
    task = asyncio.create_task(line.present("ignored", "reference part"))
    await asyncio.sleep(0.05)
    assert events == [("TeachPartRequested", {"what": "reference part"})]
    assert not task.done()
    line.confirm_part()
    await asyncio.wait_for(task, 1.0)
    # Without anyone to ask it returns at once (scripts put the part in place).
    await asyncio.wait_for(LineFixture().present(None, "good part 1"), 1.0)


async def test_the_line_has_no_simulator_and_fixed_optics():
    line = LineFixture()
    with pytest.raises(NotFoundError, match="hardware mode"):
        line.place("lens")
    assert line.describe() is None and line.current_part() is None
    assert await line.prepare_scanner(10, 10, field_mm=(5, 5)) is None
    assert line.expected_display() is None and line.make_devices() is None
    await line.prepare_camera("area")
    await line.load("lens")


async def test_the_simulator_places_parts_and_prepares_optics():
    bench = _Bench()
    fx = SimFixture(bench, own=True, require_parts=True)
    await fx.start("lens-ok")
    assert bench.calls == [("start",), ("place", "lens-ok"), ("prime",)]
    assert fx.current_part() == "lens-ok" and fx.describe() == {"name": "lens-ok"}
    assert await fx.prepare_scanner(8, 9, angular=None) == (5, 7)
    await fx.prepare_camera("lfg")
    await fx.load(None)  # a job without a placed part: nothing to put back
    await fx.load("lens-bubble")
    with pytest.raises(TeachError, match="no simulated scene"):
        await fx.present(None, "reference part")
    from station.errors import InvalidRequestError

    with pytest.raises(InvalidRequestError, match="invalid scene"):
        fx.place("broken")
    await fx.close()
    assert bench.calls[-1] == ("stop",)
    # Not required (station inspect, the evaluation): the part in place is used.
    await SimFixture(_Bench()).present(None, "reference part")


def test_a_method_context_carries_a_fixture():
    assert isinstance(MethodContext(devices={}).fixture, LineFixture)
    assert isinstance(MethodContext(devices={}, bench=_Bench()).fixture, SimFixture)
    line = LineFixture()
    assert MethodContext(devices={}, fixture=line).fixture is line


def test_station_code_never_asks_for_the_simulator_and_routes_touch_no_private_member():
    probe = re.compile(r"bench is not None|bench is None|hasattr\(ctx\.bench|getattr\(ctx\.bench")
    private = re.compile(r"station\._[a-z]|getattr\(station, \"_")
    found = []
    for path in STATION.rglob("*.py"):
        text = path.read_text()
        found += [f"{path.name}: {m.group(0)}" for m in probe.finditer(text)]
        if "api" in path.parts:
            found += [f"{path.name}: {m.group(0)}" for m in private.finditer(text)]
    assert found == []

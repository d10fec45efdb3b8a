"""Fixtures for the station tests.

Two tiers, as in ophyd-async: *mock* stations run a fake method on fake devices
(instant, for orchestration: states, queue, idempotency, auth, restart), and
*sim* stations run the real scanner methods on the bench's device simulators
through the real drivers (tiny 48×48×5×5 renders of a 12 mm lens).
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from pathlib import Path
from typing import Any, ClassVar

import httpx
import numpy as np
import pytest
import uvicorn
import yaml

from drivers.errors import DeviceFaultError
from station.app import create_app
from station.inspection.methods import Acquisition, Processed, base
from station.settings import load_settings

ADMIN = "test-admin-token-0123456789"
AUTH = {"Authorization": f"Bearer {ADMIN}"}

LENS = {
    "name": "lens-small-ok",
    "object": {"kind": "lens", "diameter_mm": 12.0, "center_thickness_mm": 3.0,
               "front_radius_mm": 30.0, "back_radius_mm": -30.0, "ior": 1.5},
    "variation": {"shift_sigma_mm": 0.03, "radius_rel_sigma": 0.002},
}
BUBBLE = {**LENS, "name": "lens-small-bubble",
          "defects": [{"kind": "bubble", "center_mm": [1.5, -1.0, 0.0], "radius_mm": 0.4}]}
ABSORBER = {**LENS, "name": "lens-small-absorber",
            "defects": [{"kind": "absorber", "center_mm": [-2.0, 1.5, 0.0], "radius_mm": 0.4}]}

ACQ = {"spatial": [48, 48], "angular": [5, 5], "field_mm": [16, 16], "timeout_s": 30}
TEACH = {"parts": [f"lens-small-ok#{k}" for k in range(1, 5)]}


def sim_recipe(rid: str, method: str, floor: float) -> dict[str, Any]:
    return {"id": rid, "method": method, "description": f"test {method}", "acquisition": ACQ,
            "threshold": {"strategy": "sigma", "k": 6, "per_pixel": True, "floor": floor},
            "masks": {"edge_margin_mm": 1.0}, "tolerance": "1/2×0.25", "teach": TEACH}


# ---------------------------------------------------------------- mock tier
class FakeScanner:
    """A device with the driver's lifecycle; ``gate`` holds scans, ``fault`` fails them."""

    def __init__(self) -> None:
        self.connected = False
        self.fault: str | None = None
        self.broken = False  # connect() fails while True (the fault is not gone)
        self.gate: asyncio.Event | None = None
        self.scans = 0
        self.stops: list[bool] = []
        self.defect_at: tuple[int, int] | None = None
        self.process_gate: threading.Event | None = None  # holds FakeMethod.process

    async def connect(self, timeout_s: float = 5.0) -> None:
        if self.broken:
            raise DeviceFaultError("laser interlock open", device="scanner", code="interlock")
        self.connected = True

    async def scan(self) -> np.ndarray:
        if self.gate is not None:
            await self.gate.wait()
        if self.fault:
            text, self.fault = self.fault, None
            raise DeviceFaultError(text, device="scanner", code="laser_fault")
        self.scans += 1
        img = np.zeros((16, 16), np.float32) + 0.01 * (np.arange(16) % 2)
        if self.defect_at is not None:
            r, c = self.defect_at
            img[r : r + 2, c : c + 2] = 5.0
        return img

    async def stop(self, success: bool = True) -> None:
        self.stops.append(success)

    async def close(self) -> None:
        self.connected = False


class FakeMethod:
    name: ClassVar[str] = "test-fake"
    devices: ClassVar[tuple[str, ...]] = ("scanner",)
    needs_teach: ClassVar[bool] = False

    async def teach(self, ctx, recipe, progress):
        return {}

    async def acquire(self, ctx, recipe) -> Acquisition:
        scanner = ctx.device("scanner")
        img = await scanner.scan()
        x = np.arange(16) * 0.5
        return Acquisition({"image": img}, x, x.copy(), timings_s={"acquisition": 0.0},
                           meta={"gate": scanner.process_gate})

    def process(self, acq, taught, recipe) -> Processed:
        gate = acq.meta.get("gate")
        if gate is not None:
            assert gate.wait(30), "test never released the processing gate"
        img = acq.data["image"]
        return Processed(img, acq.x_mm, acq.y_mm, np.ones(img.shape, bool))


@pytest.fixture
def fake_method():
    base.register(FakeMethod)
    yield FakeMethod
    base._REGISTRY.pop(FakeMethod.name, None)


def write_recipes(folder: Path, recipes: list[dict[str, Any]]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for r in recipes:
        (folder / f"{r['id']}.yaml").write_text(yaml.safe_dump(r))
    return folder


FAKE_RECIPE = {"id": "fake", "method": "test-fake", "threshold": {"strategy": "fixed",
               "value": 1.0}, "masks": {"object_only": False}, "tolerance": "1/1×0.5"}


@pytest.fixture
def mock_settings(tmp_path, fake_method):
    def make(**overrides):
        recipes = write_recipes(tmp_path / "recipes", [FAKE_RECIPE])
        kw = {"mode": "hardware", "var_dir": tmp_path / "var", "recipes_dir": recipes,
              "warm_kernels": False, "admin_token": ADMIN}
        return load_settings(tmp_path / "none.yaml", **{**kw, **overrides})

    return make


@contextlib.asynccontextmanager
async def client_for(app):
    """Run the app's lifespan and give an httpx client on it (ASGI, no sockets)."""
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://station",
                                     headers=AUTH, timeout=60) as client:
            yield client


@contextlib.asynccontextmanager
async def mock_station(settings, scanner: FakeScanner | None = None, **kw):
    scanner = scanner or FakeScanner()
    app = create_app(settings, devices={"scanner": scanner}, **kw)
    async with client_for(app) as client:
        client.station = app.state.station
        client.scanner = scanner
        yield client


async def serve(app):
    """The app under uvicorn on a free port: ``(server, task, url)`` once it listens; the
    caller sets ``server.should_exit`` and awaits ``task``."""
    config = uvicorn.Config(app, host="127.0.0.1", port=0, lifespan="on", log_level="warning")
    server = uvicorn.Server(config)
    task = asyncio.create_task(server.serve(), name="uvicorn")
    async with asyncio.timeout(30):
        while not server.started:
            if task.done():
                task.result()
            await asyncio.sleep(0.02)
    port = server.servers[0].sockets[0].getsockname()[1]
    return server, task, f"http://127.0.0.1:{port}"


async def wait_result(client, job_id: str, timeout_s: float = 30.0) -> dict:
    """Poll until the job left Processing."""
    async with asyncio.timeout(timeout_s):
        while True:
            r = await client.get(f"/api/v1/results/{job_id}")
            assert r.status_code == 200, r.text
            body = r.json()
            if body["result_state"] != "Processing":
                return body
            await asyncio.sleep(0.02)


# ---------------------------------------------------------------- sim tier
@pytest.fixture
def sim_settings(tmp_path):
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    for scene in (LENS, BUBBLE, ABSORBER):
        (scenes / f"{scene['name']}.yaml").write_text(yaml.safe_dump(scene))
    recipes = write_recipes(tmp_path / "recipes", [sim_recipe("cmd-small", "cmd", 0.05),
                                                   sim_recipe("psd-small", "psd", 0.02)])

    def make(**overrides):
        kw = {"mode": "simulator", "var_dir": tmp_path / "var", "recipes_dir": recipes,
              "scenes_dir": scenes, "warm_kernels": False, "admin_token": ADMIN,
              "simulator": {"scene": "lens-small-ok", "devices": ["scanner", "psd"]}}
        return load_settings(tmp_path / "none.yaml", **{**kw, **overrides})

    return make

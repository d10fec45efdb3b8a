"""The dashboard's read-only views, without a browser: counters and cycle-time trend from
the store, device status from drivers and conditions, scenes and charts in hardware mode,
and the static files' safety."""

from __future__ import annotations

import time
import uuid
from dataclasses import dataclass

import httpx
import pytest

from station.app import create_app
from station.settings import Settings
from station.state import Condition

ADMIN = "admin-token-dashboard-views-01"


@dataclass(frozen=True)
class _Info:
    width: int
    height: int
    pixel_formats: tuple[str, ...]
    gain_db: float


class _FakeCamera:
    """A connected camera driver as the station sees one: ``info`` after connect."""

    info = None

    async def connect(self, timeout_s: float = 5.0) -> _Info:
        self.info = _Info(640, 480, ("Mono8", "Mono12"), float("nan"))
        return self.info

    async def stop(self, success: bool = True) -> None:
        pass

    async def close(self) -> None:
        self.info = None


class _FakeLfg(_FakeCamera):
    """Answers connect but never reports its identity (``info`` stays ``None``)."""

    async def connect(self, timeout_s: float = 5.0) -> None:
        return None


@pytest.fixture
async def client(tmp_path):
    settings = Settings(mode="hardware", var_dir=tmp_path / "var", recipes_dir=tmp_path / "r",
                        scenes_dir=tmp_path / "scenes", warm_kernels=False, admin_token=ADMIN)
    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "x.yaml").write_text("name: x\nobject: {kind: plate}\n")
    app = create_app(settings, devices={"camera": _FakeCamera(), "lfg": _FakeLfg(),
                                        "psd": _FakeLfg()})
    async with app.router.lifespan_context(app):
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app),
                                     base_url="http://station",
                                     headers={"Authorization": f"Bearer {ADMIN}"}) as c:
            c.station = app.state.station
            yield c


def _job(store, verdict, state="Completed", *, age_s=2.0, timings=None, recipe="r1"):
    job_id = uuid.uuid4().hex
    store.insert_job({"job_id": job_id, "part_id": f"p-{job_id[:4]}", "recipe_id": recipe,
                      "recipe_version": 1, "created_at": time.time() - age_s})
    store.finish_job(job_id, state, verdict, None,
                     {"verdict": verdict, "defects": [], "timings_s": timings or {}})
    return job_id


async def test_stats_counts_yield_and_trend(client):
    store = client.station.store
    empty = (await client.get("/api/v1/dashboard/stats")).json()
    assert empty["parts"] == 0 and empty["yield"] is None
    assert empty["cycle_s"] == {"n": 0, "min": None, "mean": None, "max": None}
    _job(store, "OK", age_s=1.5, timings={"queued": 0.5, "acquisition": 0.25,
                                          "processing": 0.5})
    _job(store, "OK", age_s=3.0)
    _job(store, "NOK", age_s=2.0, recipe="r2")
    _job(store, None, "Failed", age_s=0.5)
    _job(store, None, "Aborted", age_s=0.5)
    store.insert_job({"job_id": "in-flight", "part_id": "p-x", "recipe_id": "r1",
                      "recipe_version": 1, "created_at": time.time()})
    s = (await client.get("/api/v1/dashboard/stats")).json()
    assert (s["parts"], s["ok"], s["nok"], s["errors"], s["failed"], s["aborted"],
            s["processing"]) == (5, 2, 1, 2, 1, 1, 1)
    assert s["yield"] == pytest.approx(2 / 3, abs=1e-6)
    # The trend holds the completed jobs only, oldest first, with their stage timings.
    assert [p["verdict"] for p in s["trend"]] == ["OK", "OK", "NOK"]
    assert [p["total_s"] for p in s["trend"]] == pytest.approx([1.5, 3.0, 2.0], abs=0.3)
    # The cycle leaves out the queue wait (0.5 s of the first job).
    assert [p["cycle_s"] for p in s["trend"]] == pytest.approx([1.0, 3.0, 2.0], abs=0.3)
    assert s["trend"][0]["acquisition_s"] == 0.25 and s["trend"][0]["processing_s"] == 0.5
    assert s["trend"][0]["interval_s"] is None
    assert s["trend"][1]["interval_s"] == pytest.approx(0.0, abs=0.3)
    assert s["cycle_s"]["n"] == 3
    assert s["cycle_s"]["min"] == pytest.approx(1.0, abs=0.3)
    assert s["cycle_s"]["max"] == pytest.approx(3.0, abs=0.3)
    assert s["cycle_s"]["mean"] == pytest.approx(2.0, abs=0.3)
    # The window and the recipe filter narrow the trend, not the counters.
    w = (await client.get("/api/v1/dashboard/stats", params={"window": 2})).json()
    assert [p["verdict"] for p in w["trend"]] == ["OK", "NOK"] and w["parts"] == 5
    r2 = (await client.get("/api/v1/dashboard/stats", params={"recipe_id": "r2"})).json()
    assert [p["verdict"] for p in r2["trend"]] == ["NOK"]
    assert (await client.get("/api/v1/dashboard/stats", params={"window": 0})).status_code == 422


async def test_device_status_from_drivers_and_conditions(client):
    items = {d["kind"]: d for d in (await client.get("/api/v1/dashboard/devices")).json()["items"]}
    assert list(items) == ["scanner", "psd", "camera", "lfg"]
    assert items["scanner"]["status"] == "absent" and items["scanner"]["driver"] is None
    assert items["camera"]["status"] == "connected"
    # Dataclass info becomes JSON: tuples as lists, a NaN as null.
    assert items["camera"]["info"] == {"width": 640, "height": 480,
                                       "pixel_formats": ["Mono8", "Mono12"], "gain_db": None}
    assert items["lfg"]["status"] == "disconnected"
    client.station.sm.conditions.append(Condition("timeout", "PSD did not answer", "psd"))
    client.station.sm.conditions.append(Condition("os_error", "disk full", "station"))
    body = (await client.get("/api/v1/dashboard/devices")).json()
    items = {d["kind"]: d for d in body["items"]}
    assert items["psd"]["status"] == "fault"
    assert items["psd"]["conditions"][0]["text"] == "PSD did not answer"
    assert body["station_conditions"][0]["code"] == "os_error"


async def test_hardware_mode_has_no_scenes_and_whoami(client):
    assert (await client.get("/api/v1/dashboard/scenes")).json() == {"items": [],
                                                                      "mode": "hardware"}
    me = (await client.get("/api/v1/dashboard/whoami")).json()
    assert me["role"] == "admin" and me["mode"] == "hardware"
    anon = await client.get("/api/v1/dashboard/whoami", headers={"Authorization": ""})
    assert anon.status_code == 401


async def test_page_and_static_files(client):
    page = await client.get("/", headers={"Authorization": ""})
    assert page.status_code == 200 and "<title>Inspection station</title>" in page.text
    for name, mime in (("app.js", "text/javascript"), ("app.css", "text/css"),
                       ("chart.js", "text/javascript"), ("favicon.svg", "image/svg+xml")):
        r = await client.get(f"/static/{name}", headers={"Authorization": ""})
        assert r.status_code == 200 and r.headers["content-type"].startswith(mime), name
    for bad in ("/static/../app.py", "/static/%2e%2e/%2e%2e/pyproject.toml", "/static/",
                "/static/nope.js"):
        assert (await client.get(bad)).status_code == 404, bad


# ---------------------------------------------------------------- a real camera, disconnected
# Regression (issue 13): ``GenICamCamera.info`` used to raise NotConnectedError, so the
# devices page answered 503 "camera not connected" exactly when the operator needed it.
def _viky() -> str:
    import os

    import genicam

    return os.path.join(os.path.dirname(os.path.realpath(genicam.__file__)), "viky.cti")


_VIKY = _viky()


def _genicam_station(tmp_path, cti):
    from drivers.camera import GenICamCamera

    settings = Settings(mode="hardware", var_dir=tmp_path / "var", recipes_dir=tmp_path / "r",
                        warm_kernels=False, admin_token=ADMIN)
    cam = GenICamCamera(cti, device=0, name="camera")
    return create_app(settings, devices={"camera": cam}), cam


async def _devices(app) -> httpx.Response:
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app),
                                 base_url="http://station",
                                 headers={"Authorization": f"Bearer {ADMIN}"}) as c:
        return await c.get("/api/v1/dashboard/devices")


async def test_devices_lists_a_camera_that_was_unplugged_as_disconnected(tmp_path):
    app, cam = _genicam_station(tmp_path, _VIKY)
    async with app.router.lifespan_context(app):
        assert cam.connected and cam.info is not None
        await cam.close()  # the cable is pulled: the driver no longer holds the camera
        assert cam.info is None  # never raises
        r = await _devices(app)
    assert r.status_code == 200, r.text
    item = next(i for i in r.json()["items"] if i["kind"] == "camera")
    assert item["status"] == "disconnected" and item["info"] is None
    assert item["driver"] == "GenICamCamera"


async def test_devices_lists_a_camera_that_never_connected(tmp_path):
    app, _ = _genicam_station(tmp_path, [])  # no GenTL producer: connect fails at start
    async with app.router.lifespan_context(app):
        r = await _devices(app)
    assert r.status_code == 200, r.text
    item = next(i for i in r.json()["items"] if i["kind"] == "camera")
    # The failed connect raised a condition naming the camera: shown as a fault, with it.
    assert item["status"] == "fault" and item["info"] is None
    assert any("GenTL producer" in c["text"] for c in item["conditions"])

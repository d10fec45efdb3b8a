"""Issue 27 regressions on the REST side: idempotency keys per caller, bounded scene
bodies validated off the event loop."""

from __future__ import annotations

import threading

import pytest

from station.api.limits import MAX_NODES, check_scene_shape
from station.app import create_app
from tests.station.conftest import LENS, client_for, mock_station, wait_result


async def test_idempotency_keys_are_scoped_per_caller(mock_settings):
    async with mock_station(mock_settings()) as c:
        await c.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        heads = []
        for _ in range(2):
            tok = (await c.post("/api/v1/tokens", json={"role": "line"})).json()["token"]
            heads.append({"Authorization": f"Bearer {tok}", "Idempotency-Key": "k-1"})
        a = await c.post("/api/v1/jobs", json={"part_id": "a", "recipe_id": "fake"},
                         headers=heads[0])
        # Another caller, the same key, another body: its own job, not a 409/422.
        b = await c.post("/api/v1/jobs", json={"part_id": "b", "recipe_id": "fake"},
                         headers=heads[1])
        assert a.status_code == b.status_code == 202, (a.text, b.text)
        assert a.json()["job_id"] != b.json()["job_id"]
        assert not b.json()["replayed"]
        # The same caller again: the replay of its own job.
        again = await c.post("/api/v1/jobs", json={"part_id": "a", "recipe_id": "fake"},
                             headers=heads[0])
        assert again.json() == {**a.json(), "replayed": True}
        for r in (a, b):
            assert (await wait_result(c, r.json()["job_id"]))["part_id"] in ("a", "b")


def test_scene_shape_stops_at_the_first_limit():
    class Counting(list):
        touched = 0

        def __iter__(self):
            Counting.touched += 1
            return super().__iter__()

    huge = Counting([{}] * 120_000)
    with pytest.raises(ValueError, match="120000 items; at most 62 defects"):
        check_scene_shape({**LENS, "defects": huge})
    assert Counting.touched == 0, "the defect list must be refused by its length alone"
    with pytest.raises(ValueError, match="nests deeper"):
        deep: dict = {}
        node = deep
        for _ in range(20):
            node["x"] = {}
            node = node["x"]
        check_scene_shape({**LENS, "extra": deep})
    with pytest.raises(ValueError, match=f"more than {MAX_NODES} values"):
        check_scene_shape({**LENS, **{k: [[0] * 60 for _ in range(60)] for k in "abc"}})
    check_scene_shape({**LENS, "defects": [{"kind": "bubble"}] * 62})  # the limit itself


async def test_inline_scene_flood_is_422_and_valid_scenes_validate_off_the_loop(
        sim_settings, monkeypatch):
    app = create_app(sim_settings())
    async with client_for(app) as c:
        r = await c.put("/api/v1/sim/part", json={"scene": {**LENS, "defects": [{}] * 120_000}})
        assert r.status_code == 422 and "at most 62 defects" in r.json()["error"]["message"]
        fixture = app.state.station.rig.fixture
        where = []
        place = fixture.place

        def spy(scene):
            where.append(threading.current_thread() is threading.main_thread())
            return place(scene)

        monkeypatch.setattr(fixture, "place", spy)
        r = await c.put("/api/v1/sim/part", json={"scene": {**LENS, "name": "inline"}})
        assert r.status_code == 200, r.text
        assert where == [False], "scene validation must run in a worker thread"
        assert (await c.get("/api/v1/sim/part")).json()["name"] == "inline"


async def test_a_clients_failed_logins_never_lock_out_another_client(mock_settings):
    """REST login failures are counted per client address: a burst of wrong tokens from one
    address (a misconfigured HMI) leaves the admin on another address unaffected (issue 27,
    finding 2, on the REST side)."""
    import httpx

    from tests.station.conftest import AUTH

    settings = mock_settings(auth={"max_failures": 5, "failure_window_s": 60})
    app = create_app(settings)
    async with client_for(app):
        def at(host: str) -> httpx.AsyncClient:
            return httpx.AsyncClient(transport=httpx.ASGITransport(app=app, client=(host, 1)),
                                     base_url="http://station", timeout=60)

        async with at("10.0.0.66") as hmi, at("10.0.0.7") as admin:
            bad = {"Authorization": "Bearer stale-token-of-the-hmi"}
            codes = [(await hmi.get("/api/v1/system", headers=bad)).status_code
                     for _ in range(25)]
            assert codes[:5] == [401] * 5 and set(codes[5:]) == {429}
            ok = [(await admin.get("/api/v1/system", headers=AUTH)).status_code
                  for _ in range(20)]
            assert ok == [200] * 20  # 100 %: nobody else's failures count against it
            # the locked-out address itself is refused even with the right token
            assert (await hmi.get("/api/v1/system", headers=AUTH)).status_code == 429

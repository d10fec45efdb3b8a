"""What an MES integrator needs from REST (issue 25 item 8): long polls with a bounded
``?wait=``, ``since``/``until`` on the results, unknown query parameters refused, ISO 8601
times beside the epoch ones, and a webhook body with the recipe and the defect count."""

from __future__ import annotations

import asyncio
import datetime as dt
import json

import httpx
import pytest

from tests.station.conftest import FakeScanner, mock_station, wait_result
from tests.station.test_api_mock import prepare, submit


def _iso(t: float) -> str:
    return dt.datetime.fromtimestamp(t, dt.UTC).isoformat(timespec="milliseconds"
                                                          ).replace("+00:00", "Z")


@pytest.mark.parametrize("path, params", [
    ("/api/v1/results", {"sinse": "0"}),
    ("/api/v1/results", {"part_id": "p", "colour": "red"}),
    ("/api/v1/system", {"verbose": "1"}),
    ("/api/v1/results/nope", {"since": "0"}),  # since exists on the list, not here
])
async def test_unknown_query_parameter_is_422_naming_it(mock_settings, path, params):
    async with mock_station(mock_settings()) as c:
        r = await c.get(path, params=params)
        assert r.status_code == 422, r.text
        err = r.json()["error"]
        assert err["code"] == "invalid_request"
        unknown = [k for k in params if k not in ("part_id",)]
        assert [d["loc"] for d in err["detail"]] == [["query", k] for k in unknown]
        assert "unknown query parameter" in err["message"]


async def test_known_query_parameters_still_pass(mock_settings):
    async with mock_station(mock_settings()) as c:
        r = await c.get("/api/v1/results", params={"part_id": "p", "limit": 5, "since": "0"})
        assert r.status_code == 200 and r.json()["items"] == []
        assert (await c.get("/api/v1/events/recent", params={"after": 0})).status_code == 200


async def test_results_carry_iso_times_and_filter_by_finish_time(mock_settings):
    async with mock_station(mock_settings()) as c:
        await prepare(c)
        first = await wait_result(c, await submit(c, "p1"))
        second = await wait_result(c, await submit(c, "p2"))
        for res in (first, second):
            assert res["created_at_iso"] == _iso(res["created_at"])
            assert res["finished_at_iso"] == _iso(res["finished_at"])
            assert res["acknowledged_at_iso"] is None
        t1, t2 = first["finished_at"], second["finished_at"]
        assert t1 < t2

        async def parts(**params) -> list[str]:
            r = await c.get("/api/v1/results", params=params)
            assert r.status_code == 200, r.text
            return [x["part_id"] for x in r.json()["items"]]

        assert await parts(since=repr(t2)) == ["p2"]
        assert await parts(until=repr(t2)) == ["p1"]
        assert await parts(since=repr(t1), until=repr(t2)) == ["p1"]
        # ISO 8601 works the same (millisecond text: just before the epoch value)
        before_t2 = dt.datetime.fromtimestamp(t2 - 0.001, dt.UTC)
        assert await parts(since=before_t2.isoformat()) == ["p2"]
        assert await parts(since=before_t2.strftime("%Y-%m-%dT%H:%M:%S.%f")) == ["p2"]  # UTC
        assert await parts(since="1970-01-01T00:00:00Z") == ["p2", "p1"]
        assert await parts(since=repr(t2 + 1)) == []
        for bad in ("yesterday", "nan", "-5", "2026-13-01T00:00:00Z"):
            r = await c.get("/api/v1/results", params={"since": bad})
            assert r.status_code == 422 and r.json()["error"]["detail"][0]["loc"] == [
                "query", "since"], bad
        ack = (await c.post(f"/api/v1/results/{first['job_id']}/acknowledge")).json()
        assert ack["acknowledged_at_iso"] == _iso(ack["acknowledged_at"])


async def test_wait_long_polls_a_result_until_it_ends(mock_settings):
    scanner = FakeScanner()
    scanner.gate = asyncio.Event()
    async with mock_station(mock_settings(), scanner) as c:
        await prepare(c)
        job = await submit(c, "p1")
        # bounded: a short wait on a held job answers Processing
        r = await c.get(f"/api/v1/results/{job}", params={"wait": 0.05})
        assert r.status_code == 200 and r.json()["result_state"] == "Processing"
        poll = asyncio.create_task(c.get(f"/api/v1/results/{job}", params={"wait": 30}))
        page = asyncio.create_task(c.get("/api/v1/results", params={"since": "0", "wait": 30}))
        for _ in range(20):
            await asyncio.sleep(0.01)
        assert not poll.done() and not page.done()  # held while the job runs
        scanner.gate.set()
        r = await asyncio.wait_for(poll, 30)
        assert r.json()["result_state"] == "Completed"
        items = (await asyncio.wait_for(page, 30)).json()["items"]
        assert [x["job_id"] for x in items] == [job]
        # nothing to wait for: at once
        r = await c.get(f"/api/v1/results/{job}", params={"wait": 30})
        assert r.json()["result_state"] == "Completed"
        for bad in (-1, 61, "soon"):
            r = await c.get(f"/api/v1/results/{job}", params={"wait": bad})
            assert r.status_code == 422, bad
        r = await c.get("/api/v1/results", params={"wait": 61})
        assert r.status_code == 422


async def test_webhook_body_has_recipe_and_defect_count(mock_settings):
    bodies: list[dict] = []

    def handler(request: httpx.Request) -> httpx.Response:
        bodies.append(json.loads(request.content))
        return httpx.Response(204)

    hook = {"url": "https://mes.example/hook", "secret": "0123456789abcdef",
            "events": ["ResultReady"], "backoff_s": 0.01, "jitter": 0}
    async with mock_station(mock_settings(webhooks=[hook]),
                            http_transport=httpx.MockTransport(handler)) as c:
        await prepare(c)
        c.scanner.defect_at = (4, 6)
        nok = await wait_result(c, await submit(c, "bad"))
        c.scanner.defect_at = None
        ok = await wait_result(c, await submit(c, "good"))
        assert await c.station.webhooks[0].drain(10)
    assert len(nok["content"]["defects"]) == 1
    got = {b["data"]["part_id"]: b for b in bodies}
    for part, verdict, count in (("bad", "NOK", 1), ("good", "OK", 0)):
        data = got[part]["data"]
        assert (data["verdict"], data["recipe_id"], data["defect_count"]) == (
            verdict, "fake", count)
        assert data["recipe_version"] == ok["recipe_version"]
        assert got[part]["time"] == _iso(got[part]["timestamp"])


async def test_long_poll_is_bounded_by_the_setting(mock_settings):
    scanner = FakeScanner()
    scanner.gate = asyncio.Event()
    async with mock_station(mock_settings(long_poll_max_s=0), scanner) as c:
        await prepare(c)
        job = await submit(c, "p1")
        r = await c.get(f"/api/v1/results/{job}", params={"wait": 30})
        assert r.json()["result_state"] == "Processing"  # answered at once: long polls off
        r = await c.get("/api/v1/results", params={"since": "0", "wait": 30})
        assert r.json()["items"] == []
        scanner.gate.set()
        assert (await wait_result(c, job))["result_state"] == "Completed"

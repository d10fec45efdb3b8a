"""Nothing lost (issue 14 part 2): one ResultReady per ended job (after a crash too), event
ids monotonic across restarts, the durable webhook outbox, idempotency window, tokens."""

from __future__ import annotations

import asyncio
import json
import random
import time

import httpx
import pytest

from station.line.webhooks import WebhookSender
from station.store import Store
from tests.station.conftest import mock_station, wait_result

HOOK = "https://mes.example/hook"
OTHER = "https://other.example/hook"
SECRET = "0123456789abcdef"


def _hook(url=HOOK, **kw):
    return {"url": url, "secret": SECRET, "events": ["ResultReady"], "backoff_s": 0.01,
            "jitter": 0, **kw}


async def _run_job(c, part_id: str) -> dict:
    r = await c.post("/api/v1/jobs", json={"part_id": part_id, "recipe_id": "fake"})
    assert r.status_code == 202, r.text
    return await wait_result(c, r.json()["job_id"])


def _crash_with_job_in_flight(var_dir, job_id="flight", part_id="p-flight"):
    """What a kill -9 leaves: a committed job row still Processing."""
    store = Store(var_dir).open()
    store.insert_job({"job_id": job_id, "part_id": part_id, "recipe_id": "fake",
                      "recipe_version": 1, "created_at": time.time()})
    store._db.close()  # no clean close: as after a crash
    store._db = None


def _result_events(var_dir) -> list[dict]:
    store = Store(var_dir).open()
    try:
        return [e for e in store.events_after(0, 10_000) if e["type"] == "ResultReady"]
    finally:
        store.close()


# ---------------------------------------------------------------- store level
def test_aborted_at_open_gets_one_result_event_queued_for_each_endpoint(tmp_path):
    _crash_with_job_in_flight(tmp_path)
    store = Store(tmp_path)
    store.result_endpoints = [HOOK, OTHER]
    store.open()
    assert store.aborted_at_open == ["flight"]
    (ev,) = store.aborted_events
    assert ev["data"] == {"job_id": "flight", "part_id": "p-flight", "result_state": "Aborted",
                          "verdict": None, "reason": "station restarted while the job was "
                          "in flight", "recipe_id": "fake", "recipe_version": 1,
                          "defect_count": None}
    assert store.outbox_count(HOOK) == 1 and store.outbox_count(OTHER) == 1
    # Finishing it again (a late writer) changes nothing and emits nothing.
    assert store.finish_job("flight", "Completed", "OK", None, {}) is False
    store.close()
    again = Store(tmp_path).open()  # a second restart aborts nothing more
    assert again.aborted_at_open == [] and len(again.events_after(0)) == 1
    # Ids reserved after the event's id: monotonic across restarts.
    first, _ = again.reserve_event_ids(10)
    assert first > ev["id"]
    again.close()


def test_backoff_is_exponential_capped_and_jittered():
    from station.settings import WebhookConfig

    cfg = WebhookConfig(url=HOOK, secret=SECRET, backoff_s=1.0, backoff_max_s=10.0, jitter=0.5)
    s = WebhookSender(cfg, rng=random.Random(3))
    delays = [s.backoff(a) for a in range(6)]
    for a, d in enumerate(delays):
        base = min(10.0, 2.0 ** a)
        assert base * 0.5 <= d <= base
    assert len(set(delays)) == len(delays)  # jittered, not lockstep
    asyncio.run(s._client.aclose())


# ---------------------------------------------------------------- station level
async def test_every_ended_job_one_result_event_and_ids_monotonic_across_restart(
        mock_settings, tmp_path):
    settings = mock_settings()
    async with mock_station(settings) as c:
        await c.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        done = await _run_job(c, "a1")
        last_id = c.station.events.history()[-1].id
    _crash_with_job_in_flight(settings.var_dir, "crashed", "p-crash")
    seen: list[tuple[int, str, dict]] = []
    async with mock_station(settings) as c:
        # A client that saw everything up to last_id resumes after the restart and gets the
        # Aborted job's ResultReady, replayed from the results database (the SSE route
        # streams exactly this generator with the Last-Event-ID header as ``after``).
        stream = c.station.events.stream(after=last_id, types={"ResultReady"},
                                          heartbeat_s=0.2)
        async with asyncio.timeout(10):
            async for chunk in stream:
                if chunk.startswith("id: "):
                    head, _event, data = chunk.strip().split("\n")
                    seen.append((int(head[4:]), "ResultReady", json.loads(data[6:])))
                    break
        await stream.aclose()
        nxt = await _run_job(c, "a2")
        ids = [e.id for e in c.station.events.history()]
    assert seen[0][2]["job_id"] == "crashed" and seen[0][2]["result_state"] == "Aborted"
    assert seen[0][0] > last_id
    assert ids == sorted(ids) and len(set(ids)) == len(ids) and min(ids) <= seen[0][0]
    events = _result_events(settings.var_dir)
    by_job = {}
    for e in events:
        by_job.setdefault(e["data"]["job_id"], []).append(e)
    assert {j: len(v) for j, v in by_job.items()} == {
        done["job_id"]: 1, "crashed": 1, nxt["job_id"]: 1}
    assert [e["id"] for e in events] == sorted(e["id"] for e in events)


async def test_aborted_at_restart_delivered_by_webhook(mock_settings):
    calls: list[dict] = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(json.loads(request.content))
        return httpx.Response(204)

    settings = mock_settings(webhooks=[_hook()])
    _crash_with_job_in_flight(settings.var_dir)
    async with mock_station(settings, http_transport=httpx.MockTransport(handler)) as c:
        assert await c.station.webhooks[0].drain(10)
    assert [(b["type"], b["data"]["job_id"], b["data"]["result_state"]) for b in calls] == [
        ("ResultReady", "flight", "Aborted")]


async def test_outbox_survives_stop_dead_letters_and_does_not_block_others(mock_settings):
    up = {"hook": False}
    got: dict[str, list[str]] = {HOOK: [], OTHER: []}

    def handler(request: httpx.Request) -> httpx.Response:
        url = str(request.url)
        if url == OTHER:
            got[OTHER].append(json.loads(request.content)["data"]["part_id"])
            return httpx.Response(204)
        if not up["hook"]:
            raise httpx.ConnectError("receiver down", request=request)
        got[HOOK].append(json.loads(request.content)["data"]["part_id"])
        return httpx.Response(200)

    # HOOK is down and gives up after 2 attempts; OTHER keeps receiving, in order.
    settings = mock_settings(webhooks=[_hook(max_attempts=2, drain_s=0.5), _hook(OTHER)])
    transport = httpx.MockTransport(handler)
    async with mock_station(settings, http_transport=transport) as c:
        await c.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        parts = [f"o{i}" for i in range(4)]
        for p in parts:
            await _run_job(c, p)
        assert await c.station.webhooks[1].drain(10)
        assert got[OTHER] == parts
        assert await c.station.webhooks[0].drain(10)  # nothing pending: all dead
        dead = (await c.get("/api/v1/webhooks/deliveries", params={"state": "dead"})).json()
        assert len(dead["items"]) == 4 and {d["endpoint"] for d in dead["items"]} == {HOOK}
        assert all(d["attempts"] == 2 and "receiver down" in d["last_error"]
                   for d in dead["items"])
        summary = (await c.get("/api/v1/webhooks")).json()["items"]
        assert summary[0]["dead"] == 4 and summary[1]["delivered"] == 4
        # Put the oldest dead one back; now the receiver is up: delivered.
        up["hook"] = True
        oldest = min(d["id"] for d in dead["items"])
        r = await c.post(f"/api/v1/webhooks/deliveries/{oldest}/retry")
        assert r.status_code == 200
        assert (await c.post(f"/api/v1/webhooks/deliveries/{oldest}/retry")).status_code == 409
        assert await c.station.webhooks[0].drain(10)
        assert got[HOOK] == ["o0"]
        # Receiver down again; a job ends, the station stops before delivering it.
        up["hook"] = False
        c.station.webhooks[0].config = c.station.webhooks[0].config.model_copy(
            update={"max_attempts": 20, "backoff_s": 5.0})
        await _run_job(c, "late")
    # Pending across the stop, delivered after the next start.
    up["hook"] = True
    async with mock_station(settings, http_transport=transport) as c:
        assert await c.station.webhooks[0].drain(20)
        items = (await c.get("/api/v1/webhooks/deliveries", params={"endpoint": HOOK})).json()
    assert got[HOOK][-1] == "late" and got[HOOK].count("late") == 1
    assert {d["state"] for d in items["items"]} == {"delivered", "dead"}


async def test_graceful_stop_drains_the_outbox(mock_settings):
    got: list[str] = []

    async def handler(request: httpx.Request) -> httpx.Response:
        await asyncio.sleep(0.05)
        got.append(json.loads(request.content)["data"]["part_id"])
        return httpx.Response(204)

    settings = mock_settings(webhooks=[_hook(drain_s=10)])
    async with mock_station(settings, http_transport=httpx.MockTransport(handler)) as c:
        await c.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        for i in range(3):
            await _run_job(c, f"d{i}")
    assert got == ["d0", "d1", "d2"]  # all sent before the stop returned


async def test_idempotency_key_window(mock_settings):
    settings = mock_settings(jobs={"idempotency_window_s": 0.3})
    async with mock_station(settings) as c:
        await c.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        body = {"part_id": "k1", "recipe_id": "fake"}
        h = {"Idempotency-Key": "key-1"}
        a = (await c.post("/api/v1/jobs", json=body, headers=h)).json()
        b = (await c.post("/api/v1/jobs", json=body, headers=h)).json()
        assert b["job_id"] == a["job_id"] and b["replayed"] is True
        await wait_result(c, a["job_id"])
        await asyncio.sleep(0.4)
        d = (await c.post("/api/v1/jobs", json=body, headers=h)).json()
        assert d["job_id"] != a["job_id"] and d["replayed"] is False
        await wait_result(c, d["job_id"])


# ---------------------------------------------------------------- tokens
async def test_tokens_hashed_expiring_revocable_and_audited(mock_settings):
    settings = mock_settings()
    async with mock_station(settings) as c:
        made = (await c.post("/api/v1/tokens", json={"role": "line", "label": "plc"})).json()
        short = (await c.post("/api/v1/tokens", json={"role": "operator",
                                                      "expires_in_s": 0.2})).json()
        assert made["id"].startswith("tok_") and len(made["token"]) >= 40
        line = {"Authorization": f"Bearer {made['token']}"}
        assert (await c.get("/api/v1/system", headers=line)).status_code == 200
        # Only the hash is stored.
        rows = c.station.store._run(lambda db: db.execute("SELECT * FROM tokens").fetchall())
        assert all(made["token"] not in json.dumps([tuple(r) for r in rows]) for _ in [0])
        listed = (await c.get("/api/v1/tokens")).json()["items"]
        assert {t["id"] for t in listed} == {made["id"], short["id"]}
        assert all("token" not in t and "token_hash" not in t for t in listed)
        await asyncio.sleep(0.3)
        r = await c.get("/api/v1/system", headers={"Authorization": f"Bearer {short['token']}"})
        assert r.status_code == 401  # expired
        assert (await c.get("/api/v1/tokens", headers=line)).status_code == 403
        r = await c.delete(f"/api/v1/tokens/{made['id']}")
        assert r.status_code == 200 and r.json()["revoked_at"] is not None
        r = await c.get("/api/v1/system", headers=line)
        assert r.status_code == 401 and "revoked" in r.json()["error"]["message"]
        assert (await c.delete("/api/v1/tokens/tok_000000000000")).status_code == 404
        audit = (await c.get("/api/v1/audit", params={"target": made["id"]})).json()["items"]
        assert [a["action"] for a in audit] == ["token.revoke", "token.create"]
        assert (await c.get("/api/v1/tokens")).json()["items"][0]["id"] == short["id"]
        # The admin token from the settings still works.
        assert (await c.get("/api/v1/tokens", params={"revoked": True})).status_code == 200


async def test_failed_authentication_is_rate_limited(mock_settings):
    settings = mock_settings(auth={"max_failures": 3, "failure_window_s": 60})
    async with mock_station(settings) as c:
        bad = {"Authorization": "Bearer wrong-token-guess"}
        codes = [(await c.get("/api/v1/system", headers=bad)).status_code for _ in range(4)]
        assert codes == [401, 401, 401, 429]
        r = await c.get("/api/v1/system")  # even the right token, from that address
        assert r.status_code == 429 and 1 <= int(r.headers["Retry-After"]) <= 61
        assert r.json()["error"]["code"] == "too_many_auth_failures"
        assert (await c.get("/ready")).status_code in (200, 503)  # open endpoints unaffected


def test_failure_limiter_window_and_bounds():
    from station.auth import FailureLimiter, TooManyFailuresError

    now = [0.0]
    lim = FailureLimiter(2, 10.0, max_clients=3, clock=lambda: now[0])
    lim.failed("a")
    lim.failed("a")
    with pytest.raises(TooManyFailuresError) as err:
        lim.check("a")
    assert err.value.retry_after_s == 11
    lim.check("b")
    now[0] = 10.5
    lim.check("a")  # the window passed
    for k in "cdef":
        lim.failed(k)
    assert len(lim._seen) <= 3


def test_admin_token_minimum_length(tmp_path):
    from station.auth import Authenticator

    with pytest.raises(ValueError, match="at least 16"):
        Authenticator(admin_token="short", static={}, store=None)


async def test_failed_aborted_and_stopped_jobs_each_emit_one_result_event(mock_settings):
    """A device fault fails the job in acquisition and aborts the queued ones; a clean stop
    aborts the job held in acquisition: each ends with exactly one ResultReady."""
    from tests.station.conftest import FakeScanner

    settings = mock_settings()
    scanner = FakeScanner()
    async with mock_station(settings, scanner) as c:
        await c.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        scanner.gate = asyncio.Event()
        ids = [(await c.post("/api/v1/jobs", json={"part_id": f"f{i}", "recipe_id": "fake"}
                             )).json()["job_id"] for i in range(3)]
        scanner.fault = "laser interlock tripped"
        scanner.gate.set()
        states = [(await wait_result(c, j))["result_state"] for j in ids]
        assert states[0] == "Failed" and set(states[1:]) <= {"Aborted", "Failed"}
        assert (await c.post("/api/v1/system/reset")).status_code == 200
        scanner.gate.clear()  # the next job hangs in acquisition until the stop
        held = (await c.post("/api/v1/jobs", json={"part_id": "held", "recipe_id": "fake"}
                             )).json()["job_id"]
        await asyncio.sleep(0.1)
    counts: dict[str, int] = {}
    for e in _result_events(settings.var_dir):
        counts[e["data"]["job_id"]] = counts.get(e["data"]["job_id"], 0) + 1
    assert counts == dict.fromkeys([*ids, held], 1)
    store = Store(settings.var_dir).open()
    assert store.get_result(held)["result_state"] == "Aborted"
    assert store.aborted_at_open == []  # the clean stop closed it, not the restart
    store.close()


async def test_webhook_summary_hides_credentials_below_admin(mock_settings):
    op = "operator-token-0123456789"
    settings = mock_settings(webhooks=[_hook("https://user:pw@mes.example/hook?key=s3cret")],
                             auth={"tokens": {op: "operator"}})
    async with mock_station(settings) as c:
        seen = (await c.get("/api/v1/webhooks",
                            headers={"Authorization": f"Bearer {op}"})).json()["items"]
        assert seen[0]["endpoint"] == "https://mes.example/hook"
        assert (await c.get("/api/v1/webhooks/deliveries",
                            headers={"Authorization": f"Bearer {op}"})).status_code == 403
        admin = (await c.get("/api/v1/webhooks")).json()["items"]
        assert "s3cret" in admin[0]["endpoint"]


def test_events_before_the_store_wait_and_get_ids_above_the_previous_run(tmp_path):
    from station.events import EventBus

    store = Store(tmp_path).open()
    _first, last = store.reserve_event_ids(1000)  # a previous run used ids up to `last`
    bus = EventBus(wait_for_store=True)
    assert bus.publish("StateChanged", old="Starting", new="Initialized", reason="started") is None
    q = bus.subscribe()
    assert q.empty() and bus.history() == []
    with pytest.raises(RuntimeError):
        bus.allocate("ResultReady", job_id="x")
    bus.use_store(store)
    e = q.get_nowait()
    assert e.type == "StateChanged" and e.id > last
    assert bus.publish("Tick").id == e.id + 1
    store.close()


async def test_metrics_count_deliveries_without_credentials(mock_settings):
    settings = mock_settings(webhooks=[_hook("https://user:pw@mes.example/hook?key=s3cret")])
    async with mock_station(settings, http_transport=httpx.MockTransport(
            lambda r: httpx.Response(204))) as c:
        await c.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        await _run_job(c, "m1")
        assert await c.station.webhooks[0].drain(10)
        text = (await c.get("/metrics")).text
    assert ('station_webhook_deliveries_total{endpoint="https://mes.example/hook",'
            'result="delivered"} 1') in text
    assert "s3cret" not in text and "pw@" not in text


async def test_sse_last_event_id_resumes_over_http_after_a_restart(mock_settings):
    """The real route over a socket (uvicorn, port 0): Last-Event-ID from before the restart
    replays the ResultReady of the job the crash aborted."""
    from station.app import create_app
    from tests.station.conftest import FakeScanner, serve

    settings = mock_settings()
    async with mock_station(settings) as c:
        await c.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        await _run_job(c, "h1")
        last_id = c.station.events.history()[-1].id
    _crash_with_job_in_flight(settings.var_dir, "crashed-h", "p-h")
    server, task, base = await serve(create_app(settings, devices={"scanner": FakeScanner()}))
    got: dict = {}
    try:
        async with httpx.AsyncClient(base_url=base, timeout=10, headers={
                "Authorization": f"Bearer {settings.admin_token}"}) as client:
            async with client.stream("GET", "/api/v1/events",
                                     params={"types": "ResultReady", "heartbeat_s": 0.5},
                                     headers={"Last-Event-ID": str(last_id)}) as r:
                assert r.status_code == 200
                eid = None
                async for line in r.aiter_lines():
                    if line.startswith("id: "):
                        eid = int(line[4:])
                    elif line.startswith("data: "):
                        got = {"id": eid, **json.loads(line[6:])}
                        break
    finally:
        server.should_exit = True
        await asyncio.wait_for(task, 30)
    assert got["job_id"] == "crashed-h" and got["result_state"] == "Aborted"
    assert got["id"] > last_id

"""Mock tier: orchestration through the REST API with a fake method on fake devices."""

from __future__ import annotations

import asyncio
from contextlib import asynccontextmanager

import pytest

from tests.station.conftest import ADMIN, FakeScanner, mock_station, wait_result


async def prepare(client, rid="fake"):
    r = await client.post(f"/api/v1/recipes/{rid}/prepare", params={"wait": "true"})
    assert r.status_code == 200, r.text
    return r.json()


@asynccontextmanager
async def gated_station(settings):
    """A prepared station whose scans wait for ``c.scanner.gate``."""
    scanner = FakeScanner()
    scanner.gate = asyncio.Event()
    async with mock_station(settings, scanner) as c:
        await prepare(c)
        yield c


async def submit(client, part_id: str) -> str:
    """Submit a job of the ``fake`` recipe; its id."""
    r = await client.post("/api/v1/jobs", json={"part_id": part_id, "recipe_id": "fake"})
    assert r.status_code == 202, r.text
    return r.json()["job_id"]


async def test_cycle_state_machine_and_result(mock_settings):
    async with mock_station(mock_settings()) as c:
        assert (await c.get("/ready")).json()["ready"] is True
        system = (await c.get("/api/v1/system")).json()
        assert system["state"] == "Initialized"
        recipes = (await c.get("/api/v1/recipes")).json()["items"]
        assert [(r["id"], r["method"], r["is_prepared"]) for r in recipes] == [
            ("fake", "test-fake", False)]
        # A job before prepare is a state error, named.
        r = await c.post("/api/v1/jobs", json={"part_id": "p1", "recipe_id": "fake"})
        assert r.status_code == 409 and "Initialized" in r.json()["error"]["message"]
        await prepare(c)
        assert (await c.get("/api/v1/system")).json()["state"] == "Ready"
        c.scanner.defect_at = (4, 6)
        r = await c.post("/api/v1/jobs", json={"part_id": "p1", "recipe_id": "fake"})
        assert r.status_code == 202
        res = await wait_result(c, r.json()["job_id"])
        assert res["result_state"] == "Completed" and res["part_id"] == "p1"
        content = res["content"]
        assert content["verdict"] == "NOK"
        assert content["defects"][0]["center_mm"] == [3.25, 2.25]
        assert content["defects"][0]["area_mm2"] == 1.0
        timings = content["timings_s"]
        assert set(timings) >= {"queued", "acquisition", "transfer", "processing",
                                "persistence", "total"}
        assert timings["total"] >= timings["processing"] + timings["persistence"]
        c.scanner.defect_at = None
        r = await c.post("/api/v1/jobs", json={"part_id": "p2", "recipe_id": "fake"})
        res = await wait_result(c, r.json()["job_id"])
        assert res["content"]["verdict"] == "OK" and res["content"]["reason"] is None
        await c.station.wait_idle()
        assert (await c.get("/api/v1/system")).json()["state"] == "Ready"
        types = [e["type"] for e in (await c.get("/api/v1/events/recent")).json()["items"]]
        assert {"StateChanged", "AcquisitionDone", "ResultReady", "RecipePrepared"} <= set(types)
        # Queries: by part, paged list, artifacts.
        by_part = (await c.get("/api/v1/results", params={"part_id": "p1"})).json()["items"]
        assert [x["part_id"] for x in by_part] == ["p1"]
        page = (await c.get("/api/v1/results", params={"limit": 1})).json()
        assert page["items"][0]["part_id"] == "p2" and page["next"] is not None
        page2 = (await c.get("/api/v1/results", params={"limit": 1,
                                                        "before": page["next"]})).json()
        assert page2["items"][0]["part_id"] == "p1"
        png = await c.get(f"/api/v1/results/{by_part[0]['job_id']}/artifacts/score.png")
        assert png.status_code == 200 and png.content[:8] == b"\x89PNG\r\n\x1a\n"
        metrics = (await c.get("/metrics")).text
        assert 'station_verdicts_total{verdict="NOK"} 1' in metrics
        assert 'station_jobs_total{result_state="Completed"} 2' in metrics


async def test_idempotency(mock_settings):
    async with mock_station(mock_settings()) as c:
        await prepare(c)
        body = {"part_id": "p1", "recipe_id": "fake"}
        h = {"Idempotency-Key": "k-1"}
        a = await c.post("/api/v1/jobs", json=body, headers=h)
        b = await c.post("/api/v1/jobs", json=body, headers=h)
        assert a.status_code == b.status_code == 202
        assert a.json()["job_id"] == b.json()["job_id"] and b.json()["replayed"] is True
        other = await c.post("/api/v1/jobs", json={**body, "part_id": "p2"}, headers=h)
        assert other.status_code == 422
        assert other.json()["error"]["code"] == "idempotency_key_reused"
        await c.station.wait_idle()
        assert len((await c.get("/api/v1/results")).json()["items"]) == 1


async def test_queue_bound_answers_503_with_retry_after(mock_settings):
    async with gated_station(mock_settings(jobs={"queue_size": 2, "retry_after_s": 3})) as c:
        ids = []
        # One job is held in acquisition, one waits in the hand-over... fill until refused.
        for i in range(10):
            r = await c.post("/api/v1/jobs", json={"part_id": f"p{i}", "recipe_id": "fake"})
            if r.status_code == 503:
                break
            assert r.status_code == 202
            ids.append(r.json()["job_id"])
            await asyncio.sleep(0.01)
        assert r.status_code == 503 and r.headers["Retry-After"] == "3"
        assert r.json()["error"]["code"] == "queue_full"
        assert len(ids) == 3  # one acquiring + two queued
        assert (await c.get("/api/v1/system")).json()["state"] == "SingleExecution"
        c.scanner.gate.set()
        for job_id in ids:
            assert (await wait_result(c, job_id))["result_state"] == "Completed"
        # The refused request left nothing behind.
        assert len((await c.get("/api/v1/results")).json()["items"]) == 3


async def test_device_fault_mid_job_error_state_and_reset(mock_settings):
    async with mock_station(mock_settings()) as c:
        await prepare(c)
        c.scanner.fault = "laser power dropped"
        r = await c.post("/api/v1/jobs", json={"part_id": "p1", "recipe_id": "fake"})
        res = await wait_result(c, r.json()["job_id"])
        assert res["result_state"] == "Failed"
        assert "laser power dropped" in res["content"]["reason"]
        system = (await c.get("/api/v1/system")).json()
        assert system["state"] == "Error"
        assert system["conditions"][0]["device"] == "scanner"
        assert system["conditions"][0]["code"] == "laser_fault"
        r = await c.post("/api/v1/jobs", json={"part_id": "p2", "recipe_id": "fake"})
        assert r.status_code == 409 and "Error" in r.json()["error"]["message"]
        # The fault is still there: reset refuses and the station stays in Error.
        c.scanner.broken = True
        r = await c.post("/api/v1/system/reset")
        assert r.status_code == 409 and "still faulted" in r.json()["error"]["message"]
        assert (await c.get("/api/v1/system")).json()["state"] == "Error"
        c.scanner.broken = False
        r = await c.post("/api/v1/system/reset")
        assert r.status_code == 200 and r.json()["state"] == "Ready"
        assert r.json()["conditions"] == []
        r = await c.post("/api/v1/jobs", json={"part_id": "p3", "recipe_id": "fake"})
        assert (await wait_result(c, r.json()["job_id"]))["result_state"] == "Completed"
        conds = (await c.get("/api/v1/conditions")).json()["items"]
        assert conds[0]["code"] == "laser_fault" and conds[0]["cleared_at"] is not None
        assert 'device="scanner",code="laser_fault"' in (await c.get("/metrics")).text


async def test_halt_makes_devices_safe_and_reset_recovers(mock_settings):
    async with mock_station(mock_settings()) as c:
        await prepare(c)
        r = await c.post("/api/v1/system/halt")
        assert r.status_code == 200 and r.json()["state"] == "Halted"
        assert False in c.scanner.stops  # stop(success=False): laser off
        r = await c.post("/api/v1/jobs", json={"part_id": "p", "recipe_id": "fake"})
        assert r.status_code == 409 and "Halted" in r.json()["error"]["message"]
        assert (await c.post("/api/v1/system/reset")).json()["state"] == "Ready"
    # Shutdown made the scanner safe too.
    assert c.scanner.stops[-1] is False and not c.scanner.connected


@pytest.mark.parametrize(
    ("path", "body", "status", "text"),
    [
        ("/api/v1/jobs", b"{not json", 422, "JSON"),
        ("/api/v1/jobs", {"part_id": "p"}, 422, "recipe_id"),
        ("/api/v1/jobs", {"part_id": "p", "recipe_id": "nope"}, 404, "unknown recipe"),
        ("/api/v1/jobs", {"part_id": "", "recipe_id": "fake"}, 422, "part_id"),
        ("/api/v1/jobs", {"part_id": "p", "recipe_id": "fake", "extra": 1}, 422, "extra"),
        ("/api/v1/recipes/nope/prepare", None, 404, "unknown recipe"),
        ("/api/v1/sim/part", {"scene": "lens"}, 404, "simulator"),
    ],
)
async def test_bad_input_is_4xx_and_changes_nothing(mock_settings, path, body, status, text):
    async with mock_station(mock_settings()) as c:
        await prepare(c)
        before = (await c.get("/api/v1/system")).json()
        if isinstance(body, bytes):
            r = await c.post(path, content=body, headers={"content-type": "application/json"})
        elif path.endswith("/part"):
            r = await c.put(path, json=body)
        else:
            r = await c.post(path, json=body)
        assert r.status_code == status, r.text
        assert text in r.json()["error"]["message"]
        after = (await c.get("/api/v1/system")).json()
        assert after["state"] == before["state"] == "Ready"
        assert (await c.get("/api/v1/results")).json()["items"] == []


async def test_oversized_body_413(mock_settings):
    async with mock_station(mock_settings(max_body_bytes=2048)) as c:
        await prepare(c)
        r = await c.post("/api/v1/jobs", json={"part_id": "p" * 5000, "recipe_id": "fake"})
        assert r.status_code == 413 and "exceeds the limit of 2048" in r.json()["error"]["message"]
        assert (await c.get("/api/v1/results")).json()["items"] == []


async def test_auth_roles(mock_settings):
    async with mock_station(mock_settings()) as c:
        r = await c.get("/api/v1/system", headers={"Authorization": ""})
        assert r.status_code == 401 and r.headers["WWW-Authenticate"] == "Bearer"
        r = await c.get("/api/v1/system", headers={"Authorization": "Bearer wrong"})
        assert r.status_code == 401
        assert (await c.get("/ready", headers={"Authorization": ""})).status_code == 200
        tokens = {}
        for role in ("operator", "line"):
            r = await c.post("/api/v1/tokens", json={"role": role, "label": "t"})
            assert r.status_code == 201
            tokens[role] = {"Authorization": f"Bearer {r.json()['token']}"}
        op, line = tokens["operator"], tokens["line"]
        assert (await c.get("/api/v1/recipes", headers=op)).status_code == 200
        r = await c.post("/api/v1/recipes/fake/prepare", headers=op)
        assert r.status_code == 403 and "needs 'line'" in r.json()["error"]["message"]
        r = await c.post("/api/v1/recipes/fake/prepare", params={"wait": "true"}, headers=line)
        assert r.status_code == 200
        r = await c.post("/api/v1/jobs", json={"part_id": "p", "recipe_id": "fake"}, headers=op)
        assert r.status_code == 403
        r = await c.post("/api/v1/jobs", json={"part_id": "p", "recipe_id": "fake"}, headers=line)
        assert r.status_code == 202
        job_id = r.json()["job_id"]
        await wait_result(c, job_id)
        r = await c.put("/api/v1/recipes/fake", json={"method": "test-fake"}, headers=line)
        assert r.status_code == 403
        r = await c.post(f"/api/v1/results/{job_id}/acknowledge", headers=op)
        assert r.status_code == 200 and "(operator:" in r.json()["acknowledged_by"]
        audit = (await c.get("/api/v1/audit")).json()["items"]
        assert audit[0]["action"] == "result.acknowledge"
        assert ADMIN not in str(audit)


async def test_operator_stop_and_halt_is_a_setting(mock_settings):
    """Most lines let an operator stop a station: ``auth.operator_can_stop`` allows it;
    without it Stop and Halt need the line role (and whoami tells the page which)."""
    for can_stop, want in ((False, 403), (True, 200)):
        async with asyncio.timeout(60), \
                mock_station(mock_settings(auth={"operator_can_stop": can_stop})) as c:
            r = await c.post("/api/v1/tokens", json={"role": "operator", "label": "panel"})
            op = {"Authorization": f"Bearer {r.json()['token']}"}
            who = (await c.get("/api/v1/dashboard/whoami", headers=op)).json()
            assert who["stop_role"] == ("operator" if can_stop else "line")
            await prepare(c)
            r = await c.post("/api/v1/system/continuous", json={"recipe_id": "fake"})
            assert r.status_code == 200
            r = await c.delete("/api/v1/system/continuous", headers=op)
            assert r.status_code == want, r.text
            r = await c.post("/api/v1/system/halt", headers=op)
            assert r.status_code == want, r.text
            if want == 200:
                assert r.json()["state"] == "Halted"
            else:
                assert "needs 'line'" in r.json()["error"]["message"]
            # Reset stays with the line role either way.
            assert (await c.post("/api/v1/system/reset", headers=op)).status_code == 403
            if want == 403:  # the line role ends continuous running, as a line would
                assert (await c.delete("/api/v1/system/continuous")).status_code == 200


async def test_recipe_summary_names_its_parts_and_devices(mock_settings):
    # The dashboard picks the recipe made for the part on the bench from these.
    async with mock_station(mock_settings()) as c:
        item = (await c.get("/api/v1/recipes")).json()["items"][0]
        assert item["devices"] == ["scanner"] and isinstance(item["parts"], list)
        body = (await c.get("/api/v1/recipes/fake")).json()
        body["teach"] = {**body.get("teach", {}), "parts": ["lens-a#1", "lens-a#2"],
                         "reference": "lens-b"}
        r = await c.put("/api/v1/recipes/fake", json=body)   # derived keys are dropped
        assert r.status_code == 200, r.text
        assert r.json()["parts"] == ["lens-a", "lens-b"]


async def test_recipe_versioned_and_audited(mock_settings):
    async with mock_station(mock_settings()) as c:
        await prepare(c)
        r = await c.get("/api/v1/recipes/fake")
        old = r.json()
        assert old["version"] == 1 and old["is_prepared"] is True
        r = await c.put("/api/v1/recipes/fake", json={**{k: old[k] for k in (
            "method", "threshold", "masks")}, "tolerance": "1/3×0.2"})
        assert r.status_code == 200, r.text
        new = r.json()
        assert new["version"] == 2 and new["is_prepared"] is False
        assert new["tolerance"] == ["1/3×0.2"]
        versions = (await c.get("/api/v1/recipes/fake/versions")).json()["items"]
        assert [v["version"] for v in versions] == [1, 2]
        audit = (await c.get("/api/v1/audit", params={"target": "fake"})).json()["items"]
        change = next(a for a in audit if a["action"] == "recipe.update")
        assert change["old"]["tolerance"] == ["1/1×0.5"] and change["new"]["tolerance"] == [
            "1/3×0.2"]
        bad = await c.put("/api/v1/recipes/fake", json={"method": "test-fake",
                                                        "tolerance": "3/2×0.1"})
        assert bad.status_code == 422 and "ISO 10110" in bad.json()["error"]["message"]
        assert (await c.get("/api/v1/recipes/fake")).json()["version"] == 2


async def test_restart_recovery(mock_settings):
    settings = mock_settings()
    async with gated_station(settings) as c:
        done_id = await submit(c, "done")
        c.scanner.gate.set()
        await wait_result(c, done_id)
        c.scanner.gate.clear()
        flight_id = await submit(c, "in-flight")
        # Simulate a crash: the job's row stays Processing because the station dies now.
        c.station.in_flight.clear()
        c.station.jobs._idle.set()
    async with mock_station(settings) as c:
        assert (await c.get(f"/api/v1/results/{done_id}")).json()["result_state"] == "Completed"
        res = (await c.get(f"/api/v1/results/{flight_id}")).json()
        assert res["result_state"] == "Aborted"
        assert "restarted while the job was in flight" in res["content"]["reason"]
        # The prepared recipe survived the restart.
        assert (await c.get("/api/v1/system")).json()["state"] == "Ready"


async def test_continuous_execution(mock_settings):
    async with mock_station(mock_settings()) as c:
        await prepare(c)
        r = await c.post("/api/v1/system/continuous", json={"recipe_id": "fake"})
        assert r.status_code == 200 and r.json()["state"] == "ContinuousExecution"
        async with asyncio.timeout(10):
            while True:  # poll as a client would
                if len((await c.get("/api/v1/results")).json()["items"]) >= 3:
                    break
                await asyncio.sleep(0.02)
        r = await c.post("/api/v1/recipes/fake/prepare")
        assert r.status_code == 409 and "ContinuousExecution" in r.json()["error"]["message"]
        r = await c.delete("/api/v1/system/continuous")
        assert r.status_code == 200
        await c.station.wait_idle()
        assert (await c.get("/api/v1/system")).json()["state"] == "Ready"


async def test_device_missing_at_start_is_error_until_reset(mock_settings):
    scanner = FakeScanner()
    scanner.broken = True
    async with mock_station(mock_settings(), scanner) as c:
        system = (await c.get("/api/v1/system")).json()
        assert system["state"] == "Error"
        assert system["conditions"][0]["code"] == "interlock"
        assert (await c.get("/ready")).json()["ready"] is True  # up, but in Error: see state
        scanner.broken = False
        r = await c.post("/api/v1/system/reset")
        assert r.status_code == 200 and r.json()["state"] == "Initialized"


async def test_concurrent_submits_never_overfill_or_duplicate(mock_settings):
    async with gated_station(mock_settings(jobs={"queue_size": 2})) as c:
        body = {"part_id": "same", "recipe_id": "fake"}
        same = await asyncio.gather(*(c.post("/api/v1/jobs", json=body,
                                             headers={"Idempotency-Key": "race"})
                                      for _ in range(4)))
        assert {r.status_code for r in same} == {202}
        assert len({r.json()["job_id"] for r in same}) == 1
        many = await asyncio.gather(*(c.post("/api/v1/jobs", json={"part_id": f"p{i}",
                                                                    "recipe_id": "fake"})
                                      for i in range(8)))
        codes = sorted(r.status_code for r in many)
        assert set(codes) <= {202, 503} and codes.count(202) <= 2
        c.scanner.gate.set()
        await c.station.wait_idle()
        items = (await c.get("/api/v1/results")).json()["items"]
        assert len(items) == 1 + codes.count(202)
        assert {i["result_state"] for i in items} == {"Completed"}


async def test_hardware_teach_asks_the_operator_for_each_good_part(mock_settings, tmp_path):
    from tests.station.conftest import write_recipes

    write_recipes(tmp_path / "recipes", [{
        "id": "taught", "method": "test-fake", "masks": {"object_only": False},
        "threshold": {"strategy": "sigma", "k": 5, "per_pixel": True, "floor": 0.1},
        "teach": {"n_parts": 3}, "tolerance": "1/1×0.5"}])
    async with mock_station(mock_settings()) as c:
        r = await c.post("/api/v1/recipes/taught/prepare")
        assert r.status_code == 202 and r.json()["prepare"]["state"] == "preparing"
        for i in range(3):
            async with asyncio.timeout(5):
                while True:  # the station waits for the operator's "part is in place"
                    ev = (await c.get("/api/v1/events/recent")).json()["items"]
                    asks = [e for e in ev if e["type"] == "TeachPartRequested"]
                    if len(asks) == i + 1:
                        break
                    await asyncio.sleep(0.01)
            assert asks[-1]["data"]["what"] == f"good part {i + 1} of 3"
            assert (await c.post("/api/v1/recipes/taught/prepare/continue")).status_code == 200
        async with asyncio.timeout(5):
            while True:
                if (await c.get("/api/v1/recipes/taught")).json()["is_prepared"]:
                    break
                await asyncio.sleep(0.01)
        assert c.scanner.scans == 3
        taught = c.station.book.taught(c.station.book.get("taught"))
        assert taught["score_mean"].shape == (16, 16) and int(taught["score_count"]) == 3
        assert float(taught["score_noise"]) > 0  # the taught acquisition noise (issue 11)
        job_id = (await c.post("/api/v1/jobs", json={"part_id": "p", "recipe_id": "taught"}
                               )).json()["job_id"]
        res = await wait_result(c, job_id)
        assert res["result_state"] == "Completed", res
        noise = res["content"]["acquisition_noise"]  # as noisy as at teach time: no warning
        assert noise["widened"] is False and noise["warning"] is None and noise["level"] < 1.5


async def test_clean_stop_aborts_jobs_in_flight(mock_settings):
    settings = mock_settings()
    async with gated_station(settings) as c:
        job_id = await submit(c, "cut")
    async with mock_station(settings) as c:
        res = (await c.get(f"/api/v1/results/{job_id}")).json()
        assert res["result_state"] == "Aborted"
        assert res["content"]["reason"] == "station stopped while the job was in flight"


async def test_next_acquisition_overlaps_current_processing(mock_settings):
    import threading

    scanner = FakeScanner()
    scanner.process_gate = threading.Event()
    async with mock_station(mock_settings(), scanner) as c:
        await prepare(c)
        ids = [(await c.post("/api/v1/jobs", json={"part_id": f"p{i}", "recipe_id": "fake"}
                             )).json()["job_id"] for i in range(3)]
        try:
            async with asyncio.timeout(10):
                while True:  # part 2 is acquired while part 1 is still being processed
                    if scanner.scans >= 2:
                        break
                    await asyncio.sleep(0.01)
            stages = (await c.get("/api/v1/system")).json()["in_flight"]
            assert stages[ids[0]] == "processing"
            assert stages[ids[1]] == "waiting for processing"
            assert stages[ids[2]] == "queued"  # the hand-over holds one part: bounded memory
            events = [e for e in (await c.get("/api/v1/events/recent")).json()["items"]
                      if e["type"] in ("AcquisitionDone", "ResultReady")]
            assert [(e["type"], e["data"]["job_id"]) for e in events] == [
                ("AcquisitionDone", ids[0]), ("AcquisitionDone", ids[1])]
        finally:
            # a failed check must not leave the processing thread blocked: the station
            # could not shut down and the test would hang instead of failing
            scanner.process_gate.set()
        for job_id in ids:
            assert (await wait_result(c, job_id))["result_state"] == "Completed"


async def test_halt_during_acquisition_aborts_the_job_not_error(mock_settings):
    async with gated_station(mock_settings()) as c:
        job_id = await submit(c, "h")
        await asyncio.sleep(0.05)
        assert (await c.get("/api/v1/system")).json()["in_flight"][job_id] == "acquiring"
        c.scanner.fault = "scan stopped"  # what a device does when told to stop mid-scan
        halt = await c.post("/api/v1/system/halt")
        assert halt.status_code == 200
        c.scanner.gate.set()
        res = await wait_result(c, job_id)
        assert res["result_state"] == "Aborted" and "halted" in res["content"]["reason"]
        system = (await c.get("/api/v1/system")).json()
        assert system["state"] == "Halted" and system["conditions"] == []

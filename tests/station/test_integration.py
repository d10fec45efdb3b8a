"""The daemon as a process would run it: uvicorn on port 0, SSE, webhooks, the CLI."""

from __future__ import annotations

import asyncio
import base64
import hashlib
import hmac
import json
import math

import httpx

from station.app import create_app
from station.cli import main
from tests.station.conftest import AUTH, BUBBLE, client_for, mock_station, serve, wait_result


async def test_uvicorn_lifespan_ready_and_sse(sim_settings):
    app = create_app(sim_settings(warm_kernels=True))
    server, task, url = await serve(app)
    try:
        async with httpx.AsyncClient(base_url=url, headers=AUTH, timeout=30) as c:
            # The port opens before the kernels are warm: 503 {"warming": true} until then.
            async with asyncio.timeout(60):
                while (r := await c.get("/ready")).status_code == 503:
                    assert r.json()["warming"] is True, r.text
                    await asyncio.sleep(0.05)
            assert r.status_code == 200 and r.json() == {"ready": True, "reason": "ready",
                                                          "state": "Initialized"}
            events: list[tuple[str, dict]] = []

            async def listen():
                async with c.stream("GET", "/api/v1/events",
                                    params={"types": "StateChanged,AcquisitionDone,ResultReady",
                                            "heartbeat_s": 0.2}) as resp:
                    assert resp.headers["content-type"].startswith("text/event-stream")
                    kind = None
                    async for line in resp.aiter_lines():
                        if line.startswith("event: "):
                            kind = line[7:]
                        elif line.startswith("data: "):
                            events.append((kind, json.loads(line[6:])))
                            if kind == "ResultReady":
                                return

            listener = asyncio.create_task(listen())
            r = await c.post("/api/v1/recipes/cmd-small/prepare", params={"wait": "true"})
            assert r.status_code == 200
            await c.put("/api/v1/sim/part", json={"scene": "lens-small-bubble"})
            r = await c.post("/api/v1/jobs", json={"part_id": "sse-1", "recipe_id": "cmd-small"})
            job_id = r.json()["job_id"]
            await asyncio.wait_for(listener, 30)
            kinds = [k for k, _ in events]
            # History first (Preoperational → Initialized → Ready), then the job's events.
            assert kinds[0] == "StateChanged" and events[0][1]["new"] == "Initialized"
            assert kinds.index("AcquisitionDone") < kinds.index("ResultReady")
            assert events[-1][1] == {"job_id": job_id, "part_id": "sse-1",
                                     "result_state": "Completed", "verdict": "NOK",
                                     "reason": events[-1][1]["reason"],
                                     # the third release's MES fields (issue 25 item 8)
                                     "recipe_id": "cmd-small", "recipe_version": 1,
                                     "defect_count": events[-1][1]["defect_count"]}
            assert events[-1][1]["defect_count"] >= 1
            body = (await c.get(f"/api/v1/results/{job_id}")).json()
            assert any(math.dist(d["center_mm"], BUBBLE["defects"][0]["center_mm"][:2]) < 0.5
                       for d in body["content"]["defects"])
            assert (await c.get("/docs")).status_code == 200
    finally:
        server.should_exit = True
        await asyncio.wait_for(task, 30)
    # Shutdown turned the laser off and closed the simulators.
    assert app.state.station.bench.scanner_sim.laser_on is False


async def test_webhooks_signed_retried_with_stable_id(mock_settings):
    secret = "whsec_" + base64.b64encode(b"0123456789abcdef").decode()
    calls: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(request)
        return httpx.Response(503 if len(calls) == 1 else 204)

    sleeps: list[float] = []

    async def fake_sleep(s: float) -> None:
        sleeps.append(s)

    settings = mock_settings(webhooks=[{"url": "https://mes.example/hook", "secret": secret,
                                        "events": ["ResultReady"], "backoff_s": 0.5,
                                        "jitter": 0}])
    async with mock_station(settings, http_transport=httpx.MockTransport(handler),
                            sleep=fake_sleep) as c:
        await c.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        r = await c.post("/api/v1/jobs", json={"part_id": "w1", "recipe_id": "fake"})
        await wait_result(c, r.json()["job_id"])
        await c.station.webhooks[0].drain()
    assert len(calls) == 2 and sleeps == [0.5]
    first, second = calls
    assert first.headers["webhook-id"] == second.headers["webhook-id"]
    body = second.content
    assert json.loads(body)["data"]["part_id"] == "w1"
    signed = f"{second.headers['webhook-id']}.{second.headers['webhook-timestamp']}.".encode()
    mac = hmac.new(b"0123456789abcdef", signed + body, hashlib.sha256).digest()
    assert second.headers["webhook-signature"] == "v1," + base64.b64encode(mac).decode()


def test_cli_inspect_json(sim_settings, capsys):
    s = sim_settings()
    rc = main(["inspect", "lens-small-bubble", "--method", "cmd", "--recipe", "cmd-small",
               "--recipes-dir", str(s.recipes_dir), "--scenes-dir", str(s.scenes_dir), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    # ARCHITECTURE.md's CLI shape, with the second release's ``pose`` (registered recipe)
    # and the third release's ``optics`` (null: this recipe does not measure it, issue 24),
    # ``teach`` and ``expected_false_reject_rate`` (issue 29)
    assert set(out) == {"verdict", "reason", "defects", "truth", "timings_s", "pose", "optics",
                        "teach", "expected_false_reject_rate"}
    assert set(out["pose"]) == {"shift_mm", "rotation_deg", "tilt_deg"}
    assert len(out["pose"]["shift_mm"]) == 2
    assert out["verdict"] == "NOK"
    assert set(out["defects"][0]) == {"center_mm", "area_mm2", "grade_mm", "score", "class",
                                      "signature"}
    assert out["defects"][0]["class"] in ("bubble", "inclusion", "scratch", "shape", "unknown")
    (truth,) = out["truth"]
    assert set(truth) == {"kind", "center_mm", "cnr", "detected"}
    assert truth["kind"] == "bubble" and truth["detected"] is True and truth["cnr"] >= 5
    assert {"acquisition", "transfer", "processing"} <= set(out["timings_s"])


def test_cli_errors(capsys):
    assert main(["inspect", "lens-biconvex-ok", "--method", "nope"]) == 2
    assert "unknown method 'nope'" in capsys.readouterr().err
    assert main(["inspect", "no-such-part", "--method", "cmd"]) == 2
    assert "no-such-part" in capsys.readouterr().err


async def test_admin_token_generated_once(tmp_path, fake_method, capsys, monkeypatch):
    monkeypatch.delenv("STATION_ADMIN_TOKEN", raising=False)
    from station.settings import load_settings
    from tests.station.conftest import FAKE_RECIPE, FakeScanner, write_recipes

    settings = load_settings(tmp_path / "none.yaml", mode="hardware", var_dir=tmp_path / "var",
                             recipes_dir=write_recipes(tmp_path / "r", [FAKE_RECIPE]),
                             warm_kernels=False)
    for _ in range(2):
        app = create_app(settings, devices={"scanner": FakeScanner()})
        async with client_for(app) as c:
            token = (tmp_path / "var" / "admin_token").read_text().strip()
            r = await c.get("/api/v1/system", headers={"Authorization": f"Bearer {token}"})
            assert r.status_code == 200
    err = capsys.readouterr().err
    assert err.count("generated admin token") == 1 and token in err
    assert (tmp_path / "var" / "admin_token").stat().st_mode & 0o077 == 0


def test_cli_serve_refuses_bad_settings(tmp_path, capsys):
    bad = tmp_path / "station.yaml"
    bad.write_text("mode: simulatr\n")
    assert main(["serve", "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "mode: Input should be 'simulator' or 'hardware'" in err and str(bad) in err

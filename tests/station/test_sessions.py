"""Revocation, expiry and role changes reach open sessions (issue 27, finding 1).

Before: ``GET /api/v1/events`` checked the token only at connect, so a stream of a revoked
token kept receiving events. Real uvicorn on a socket (the stream must really end).
"""

from __future__ import annotations

import asyncio
import json

import httpx

from station.app import create_app
from station.runtime.sessions import LiveSessions
from tests.station.conftest import ADMIN, FakeScanner, serve

AUTH = {"Authorization": f"Bearer {ADMIN}"}


async def _follow(base: str, token: str, seen: list, done: asyncio.Event) -> None:
    """Read the stream: data events into ``seen`` as (time, id); comments too."""
    async with httpx.AsyncClient(base_url=base, timeout=20) as c, c.stream(
            "GET", "/api/v1/events", params={"heartbeat_s": 0.3},
            headers={"Authorization": f"Bearer {token}"}) as r:
        assert r.status_code == 200
        async for line in r.aiter_lines():
            if line.startswith("data: "):
                seen.append(("data", asyncio.get_running_loop().time(), json.loads(line[6:])))
            elif line.startswith(": session ended"):
                seen.append(("end", asyncio.get_running_loop().time(), line))
            if not done.is_set() and seen:
                done.set()
    seen.append(("closed", asyncio.get_running_loop().time(), None))


async def _jobs(c: httpx.AsyncClient, n: int) -> None:
    for i in range(n):
        r = await c.post("/api/v1/jobs", json={"part_id": f"p{i}", "recipe_id": "fake"})
        assert r.status_code in (202, 503), r.text
        await asyncio.sleep(0.05)


async def test_revoke_and_expiry_end_open_streams(mock_settings):
    settings = mock_settings(auth={"session_recheck_s": 0.2})
    server, task, base = await serve(create_app(settings, devices={"scanner": FakeScanner()}))
    try:
        async with httpx.AsyncClient(base_url=base, timeout=20, headers=AUTH) as c:
            assert (await c.post("/api/v1/recipes/fake/prepare",
                                 params={"wait": "true"})).status_code == 200
            tok = (await c.post("/api/v1/tokens", json={"role": "operator"})).json()
            short = (await c.post("/api/v1/tokens",
                                  json={"role": "operator", "expires_in_s": 1.5})).json()
            seen: list = []
            seen_short: list = []
            started, started_short = asyncio.Event(), asyncio.Event()
            follower = asyncio.create_task(_follow(base, tok["token"], seen, started))
            follower_s = asyncio.create_task(_follow(base, short["token"], seen_short,
                                                     started_short))
            await _jobs(c, 2)
            await asyncio.wait_for(started.wait(), 10)
            assert any(k == "data" for k, *_ in seen)

            r = await c.delete(f"/api/v1/tokens/{tok['id']}")
            assert r.status_code == 200
            revoked_at = asyncio.get_running_loop().time()
            await _jobs(c, 3)  # events the revoked stream must not get
            await asyncio.wait_for(follower, 10)
            after = [e for k, t, e in seen if k == "data" and t > revoked_at]
            assert after == [], f"{len(after)} events after revoke"
            assert any(k == "end" and "revoked" in e for k, _, e in seen)
            r = await c.get("/api/v1/events", headers={"Authorization": f"Bearer {tok['token']}"})
            assert r.status_code == 401

            # The 1.5 s token: its stream ends at the first check after expiry.
            await asyncio.wait_for(follower_s, 10)
            assert any(k == "end" and "no longer valid" in e for k, _, e in seen_short)
            r = await c.get("/api/v1/events",
                            headers={"Authorization": f"Bearer {short['token']}"})
            assert r.status_code == 401

            audit = (await c.get("/api/v1/audit")).json()["items"]
            ends = {a["target"]: a["new"]["reason"] for a in audit
                    if a["action"] == "session.end"}
            assert "revoked" in ends[tok["id"]] and "no longer valid" in ends[short["id"]]
            assert len(server.config.app.state.station.access.sessions) == 0
    finally:
        server.should_exit = True
        await asyncio.wait_for(task, 30)


async def test_role_change_ends_a_session_that_needs_the_old_role():
    roles = {"bearer t": ("admin", "tok_1")}
    audit: list = []
    sessions = LiveSessions(lambda a: roles.get((a or "").lower()),
                            lambda *a: audit.append(a), recheck_s=0.05)
    s = sessions.open(kind="sse", client="c", needed="line", token_id="tok_1",
                      authorization="Bearer t")
    other = sessions.open(kind="sse", client="c", needed="operator", token_id="tok_1",
                          authorization="Bearer t")
    watch = asyncio.ensure_future(sessions.watch(s))
    await asyncio.sleep(0.15)
    assert not watch.done()
    roles["bearer t"] = ("operator", "tok_1")  # downgraded
    reason = await asyncio.wait_for(watch, 2)
    assert "role changed to 'operator'" in reason
    await sessions.recheck(other)  # operator still allowed for what it needs
    assert not other.ended.is_set()
    assert await sessions.end_token("tok_1") == 1 and other.ended.is_set()
    assert [a[1] for a in audit] == ["session.end", "session.end"] and len(sessions) == 0

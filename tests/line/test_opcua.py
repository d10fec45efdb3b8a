"""OPC UA server: a real asyncua client over Basic256Sha256 Sign&Encrypt on 127.0.0.1:0.

Mock tier (a fake method on a fake scanner, instant), so these tests check the
interface — browse, roles, methods, events, one state with REST — not optics.
"""

from __future__ import annotations

import asyncio

import pytest
from asyncua import ua
from asyncua.ua.uaerrors import BadUserAccessDenied, UaStatusCodeError

from tests.line.conftest import (
    ADMIN,
    LINE_CFG,
    LINE_TOKEN,
    OPERATOR_TOKEN,
    Events,
    call,
    client_certificate,
    node,
    subscribe_results,
    ua_client,
    until,
)
from tests.station.conftest import wait_result

SM = "VisionSystem.VisionStateMachine."
RM = "VisionSystem.RecipeManagement."
LAST = "VisionSystem.ResultManagement.LastResult."


async def read(client, path):
    return await node(client, path).read_value()


async def test_browse_prepare_start_job_event_and_variables(mock_settings, line_station):
    async with line_station(mock_settings(**LINE_CFG)) as (rest, _, line, certs), \
            ua_client(line.opcua.endpoint, certs, password=LINE_TOKEN) as ua_c:
        # Browse: the VisionSystem object after OPC 40100-1 under Objects.
        vs = await ua_c.nodes.objects.get_child(f"{ua_c.ns}:VisionSystem")
        names = {(await n.read_browse_name()).Name for n in await vs.get_children()}
        assert {"VisionStateMachine", "RecipeManagement", "ResultManagement", "SystemState",
                "Diagnostics"} <= names
        methods = {(await m.read_browse_name()).Name
                   for m in await node(ua_c, SM[:-1]).get_methods()}
        assert methods == {"StartSingleJob", "StartContinuous", "Stop", "Abort", "Halt",
                           "Reset"}
        assert await read(ua_c, SM + "CurrentState") == "Operational"
        assert await read(ua_c, SM + "OperationalState") == "Initialized"
        assert await call(ua_c, RM + "GetRecipeList") == [["fake"], [False]]

        handler = Events()
        await subscribe_results(ua_c, handler)
        assert await call(ua_c, RM + "PrepareRecipe", "fake") is False
        async def prepared():
            return await read(ua_c, RM + "PreparedRecipes") == ["fake"]

        await until(prepared)
        assert await read(ua_c, SM + "StationState") == "Ready"
        await call(ua_c, RM + "SelectRecipe", "fake")
        assert await read(ua_c, RM + "SelectedRecipe") == "fake"

        # A job from OPC UA (selected recipe) ...
        job_ua = await call(ua_c, SM + "StartSingleJob", "", "part-ua", "")
        ev = await handler.next()
        assert (ev.ResultId, ev.PartId, ev.RecipeId, ev.Verdict, ev.ResultState,
                ev.DefectCount) == (job_ua, "part-ua", "fake", "OK", "Completed", 0)
        # ... that REST sees as the same job, with the same verdict.
        r = await wait_result(rest, job_ua)
        assert r["content"]["verdict"] == "OK" and r["content"]["part_id"] == "part-ua"
        async def last_is_ua_job():
            return await read(ua_c, LAST + "ResultId") == job_ua

        await until(last_is_ua_job)
        assert await read(ua_c, LAST + "Verdict") == "OK"

        # A NOK job from REST raises the event too, with the defect count.
        rest.scanner.defect_at = (6, 6)
        resp = await rest.post("/api/v1/jobs", json={"part_id": "part-rest", "recipe_id": "fake"})
        job_rest = resp.json()["job_id"]
        ev = await handler.next()
        assert (ev.ResultId, ev.PartId, ev.Verdict) == (job_rest, "part-rest", "NOK")
        assert ev.DefectCount == 1 and ev.SequenceNumber == 2
        assert await read(ua_c, LAST + "DefectCount") == 1
        state, verdict, n, body = await call(ua_c, "VisionSystem.ResultManagement."
                                             "GetResultById", job_rest)
        assert (state, verdict, n) == ("Completed", "NOK", 1) and job_rest in body

        # Unprepare: the last prepared recipe gone → Initialized, on REST too.
        await call(ua_c, RM + "UnprepareRecipe", "fake")
        system = (await rest.get("/api/v1/system")).json()
        assert system["state"] == "Initialized"
        async def initialized():
            return await read(ua_c, SM + "StationState") == "Initialized"

        await until(initialized)
        with pytest.raises(UaStatusCodeError) as err:
            await call(ua_c, SM + "StartSingleJob", "fake", "p", "")
        assert err.value.code == ua.StatusCodes.BadInvalidState
        assert "run job" in await read(ua_c, "VisionSystem.Diagnostics.LastMethodError")


async def test_continuous_stop_and_abort(mock_settings, line_station):
    async with line_station(mock_settings(**LINE_CFG)) as (rest, station, line, certs), \
            ua_client(line.opcua.endpoint, certs, password=LINE_TOKEN) as ua_c:
        await rest.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        handler = Events()
        await subscribe_results(ua_c, handler)
        await call(ua_c, SM + "StartContinuous", "fake", "c")
        assert station.sm.state.value == "ContinuousExecution"
        for _ in range(3):
            assert (await handler.next()).PartId.startswith("c-")
        await call(ua_c, SM + "Stop")
        await station.wait_idle()
        assert station.sm.state.value == "Ready"
        # Abort: continuous mode ends and the station is back in Ready.
        await call(ua_c, SM + "StartContinuous", "fake", "d")
        await handler.next()
        assert await call(ua_c, SM + "Abort") >= 0
        await station.wait_idle()
        assert (await rest.get("/api/v1/system")).json()["state"] == "Ready"


async def test_security_roles_and_bad_input(mock_settings, line_station, tmp_path):
    async with line_station(mock_settings(**LINE_CFG)) as (rest, station, line, certs):
        ep = line.opcua.endpoint
        # Only Basic256Sha256 Sign&Encrypt endpoints, no anonymous token.
        async with ua_client(ep, certs, password=OPERATOR_TOKEN) as ua_c:
            eps = await ua_c.get_endpoints()
            assert {(e.SecurityPolicyUri.rsplit("#", 1)[-1], e.SecurityMode) for e in eps} == {
                ("Basic256Sha256", ua.MessageSecurityMode.SignAndEncrypt)}
            kinds = {t.TokenType for e in eps for t in e.UserIdentityTokens}
            assert ua.UserTokenType.Anonymous not in kinds
            # Operator may read and list, not start jobs or halt.
            assert await call(ua_c, RM + "GetRecipeList") == [["fake"], [False]]
            for method, args in (("StartSingleJob", ("fake", "p", "")), ("Halt", ())):
                with pytest.raises(BadUserAccessDenied):
                    await call(ua_c, SM + method, *args)
            assert "needs 'line'" in await read(ua_c, "VisionSystem.Diagnostics.LastMethodError")
            assert station.sm.state.value == "Initialized"
        # Wrong password and no credentials are refused at session activation.
        for password in ("not-a-token", None):
            with pytest.raises(UaStatusCodeError):
                async with ua_client(ep, certs, password=password):
                    pass
        # An untrusted client application certificate is refused and kept for an admin.
        stranger = client_certificate(tmp_path / "stranger")
        with pytest.raises((UaStatusCodeError, OSError, TimeoutError, asyncio.TimeoutError)):
            async with ua_client(ep, stranger, password=ADMIN, timeout_s=5):
                pass
        rejected = list((station.settings.var_dir / "opcua" / "pki" / "rejected").glob("*.der"))
        assert len(rejected) == 1
        # Bad arguments: wrong type, too long, unknown recipe — clear status, nothing queued.
        async with ua_client(ep, certs, password=LINE_TOKEN) as ua_c:
            await rest.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
            cases = [(("fake", "x" * 201, ""), ua.StatusCodes.BadInvalidArgument),
                     (("fake", 42, ""), ua.StatusCodes.BadInvalidArgument),
                     (("nope", "p", ""), ua.StatusCodes.BadNotFound),
                     (("", "p", ""), ua.StatusCodes.BadInvalidArgument)]  # nothing selected
            for args, code in cases:
                with pytest.raises(UaStatusCodeError) as err:
                    await call(ua_c, SM + "StartSingleJob", *args)
                assert err.value.code == code, args
            with pytest.raises(UaStatusCodeError) as err:
                await node(ua_c, SM[:-1]).call_method(ua.NodeId(SM + "StartSingleJob", ua_c.ns),
                                                     "fake")
            assert err.value.code == ua.StatusCodes.BadArgumentsMissing
            with pytest.raises(UaStatusCodeError):
                await node(ua_c, SM + "CurrentState").write_value("Ready")
            assert await read(ua_c, SM + "StationState") == "Ready"
        assert (await rest.get("/api/v1/results")).json()["items"] == []


async def test_certificate_made_once_and_reused(mock_settings, line_station):
    settings = mock_settings(**LINE_CFG)
    async with line_station(settings) as (_, _, line, _):
        first = line.opcua.cert_path.read_bytes()
    async with line_station(settings) as (_, _, line, _):
        assert line.opcua.cert_path.read_bytes() == first
        key = settings.var_dir / "opcua" / "station-server.pem"
        assert key.stat().st_mode & 0o077 == 0


def test_settings_reject_bad_endpoint(mock_settings):
    with pytest.raises(ValueError, match=r"opcua\.endpoint"):
        mock_settings(opcua={"enabled": True, "endpoint": "http://127.0.0.1:4840"})


async def test_rest_unprepare_is_the_same_as_opcua(mock_settings, line_station):
    async with line_station(mock_settings(**LINE_CFG)) as (rest, _, line, certs), \
            ua_client(line.opcua.endpoint, certs, password=LINE_TOKEN) as ua_c:
        await rest.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        assert await call(ua_c, RM + "GetRecipeList") == [["fake"], [True]]
        r = await rest.delete("/api/v1/recipes/fake/prepare")
        assert r.status_code == 200 and r.json()["is_prepared"] is False
        assert await call(ua_c, RM + "GetRecipeList") == [["fake"], [False]]
        assert (await rest.delete("/api/v1/recipes/nope/prepare")).status_code == 404
        audit = (await rest.get("/api/v1/audit", params={"target": "fake"})).json()["items"]
        assert audit[0]["action"] == "recipe.unprepare"

"""OPC UA server: a real asyncua client over Basic256Sha256 Sign&Encrypt on 127.0.0.1:0.

Mock tier (a fake method on a fake scanner, instant), so these tests check the
interface — the OPC 40100-1 instance as a generic Machine Vision client finds it, roles,
methods with the spec's arguments, ``ResultReadyEventType`` with ``ResultDataType``, one
state with REST — not optics. The spec client below knows only the MachineVision namespace
and the nodeset's types (browse names, data type definitions), never our node ids.
"""

from __future__ import annotations

import asyncio
import math

import pytest
from asyncua import ua
from asyncua.ua.uaerrors import BadUserAccessDenied, UaStatusCodeError

from station.line.opcua.methods import opcua_text
from station.line.opcua.nodeset import NODESET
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

NONE = ua.Variant(None, ua.VariantType.Null)
NO_PARAMETERS = ua.Variant([], ua.VariantType.ExtensionObject)
STATION = "VisionSystem.Station."


# ---------------------------------------------------------------- a generic 40100 client
class Spec:
    """What a Machine Vision client does: find the VisionSystemType instance by its type,
    then address everything by the spec's browse names."""

    def __init__(self, client) -> None:
        self.c = client

    async def find(self) -> Spec:
        c = self.c
        await c.load_data_type_definitions()
        self.mv = await c.get_namespace_index("http://opcfoundation.org/UA/MachineVision")
        vtype = await c.nodes.base_object_type.get_child(f"{self.mv}:VisionSystemType")
        found = [o for o in await c.nodes.objects.get_children()
                 if await o.read_type_definition() == vtype.nodeid]
        assert len(found) == 1, found
        self.vs = found[0]
        return self

    async def child(self, *names: str):
        return await self.vs.get_child([f"{self.mv}:{n}" for n in names])

    async def call(self, *path: str, args=()):
        parent = await self.child(*path[:-1])
        method = await parent.get_child(f"{self.mv}:{path[-1]}")
        return await parent.call_method(method, *args)

    async def state(self, *machine: str) -> str:
        cur = await (await self.child(*machine)).get_child("0:CurrentState")
        return (await cur.read_value()).Text

    async def system_state(self) -> int:
        return int((await (await self.child("SystemState")).read_value()).State)

    def start_args(self, part: str, recipe: str = "", meas: str = ""):
        return (ua.MeasIdDataType(Id=meas), ua.PartIdDataType(Id=part),
                ua.RecipeIdExternalDataType(Id=recipe) if recipe else NONE, NONE,
                NO_PARAMETERS)

    def recipe_args(self, recipe: str):
        return (ua.RecipeIdExternalDataType(Id=recipe), NONE)


def verdict(content) -> dict:
    """``ResultContent`` (BaseDataType[]: Variants holding KeyValuePairs) as a dict."""
    pairs = [v.Value if isinstance(v, ua.Variant) else v for v in content]
    return {kv.Key.Name: kv.Value.Value if isinstance(kv.Value, ua.Variant) else kv.Value
            for kv in pairs}


async def test_spec_client_prepares_starts_and_decodes_result(mock_settings, line_station):
    """issue 26 done-when: the instance found by type, a job by the spec's methods, the
    ResultDataType decoded from the event — verdict and part id as REST has them."""
    async with line_station(mock_settings(**LINE_CFG)) as (rest, _, line, certs), \
            ua_client(line.opcua.endpoint, certs, password=LINE_TOKEN) as ua_c:
        mv = await Spec(ua_c).find()
        names = {(await n.read_browse_name()).to_string()
                 for n in await mv.vs.get_children()}
        assert {f"{mv.mv}:{n}" for n in ("VisionStateMachine", "RecipeManagement",
                                          "ResultManagement", "SafetyStateManagement",
                                          "SystemState")} <= names
        assert await mv.state("VisionStateMachine") == "Operational"
        assert await mv.state("VisionStateMachine", "AutomaticModeStateMachine") == \
            "Initialized"
        assert await mv.system_state() == 3  # ENG: nothing prepared yet

        complete, count, _, recipes, err = await mv.call(
            "RecipeManagement", "GetRecipeListFiltered",
            args=(NONE, NONE, ua.Variant(2, ua.VariantType.Int32),
                  ua.Variant(0, ua.VariantType.UInt32), ua.Variant(0, ua.VariantType.UInt32),
                  ua.Variant(0, ua.VariantType.Int32)))
        assert (complete, count, [r.Id for r in recipes], err) == (True, 1, ["fake"], 0)

        handler = Events()
        etype = await ua_c.nodes.base_event_type.get_child(f"{mv.mv}:ResultReadyEventType")
        sub = await ua_c.create_subscription(20, handler)
        await sub.subscribe_events(mv.vs, etype)

        internal, _done, err = await mv.call("RecipeManagement", "PrepareRecipe",
                                             args=mv.recipe_args("fake"))
        assert internal.Id == "fake" and err == 0

        async def ready():
            return await mv.state("VisionStateMachine", "AutomaticModeStateMachine") == "Ready"

        await until(ready)
        job, err = await mv.call("VisionStateMachine", "AutomaticModeStateMachine",
                                 "StartSingleJob", args=mv.start_args("part-ua", "fake", "m-1"))
        assert err == 0
        ev = await handler.next()
        r = await wait_result(rest, job.Id)
        assert ev.JobId.Id == job.Id and ev.ResultId.Id == job.Id
        assert ev.PartId.Id == r["part_id"] == "part-ua" and ev.MeasId.Id == "m-1"
        assert ev.ExternalRecipeId.Id == "fake" and ev.IsSimulated is False
        assert ev.ResultState == 1  # Completed
        content = verdict(ev.ResultContent)
        assert content["Verdict"] == r["content"]["verdict"] == "OK"
        assert content["DefectCount"] == 0 and '"verdict":"OK"' in content["ResultJson"]

        # A NOK job from REST: the same event, ResultManagement has it too.
        rest.scanner.defect_at = (6, 6)
        resp = await rest.post("/api/v1/jobs", json={"part_id": "part-rest", "recipe_id": "fake"})
        job_rest = resp.json()["job_id"]
        ev = await handler.next()
        assert (ev.PartId.Id, verdict(ev.ResultContent)["Verdict"]) == ("part-rest", "NOK")
        assert verdict(ev.ResultContent)["DefectCount"] == 1
        # The flat view's figures (issue 24): classes per defect, no lens figures here.
        last = STATION + "LastResult."
        assert await node(ua_c, last + "DefectClasses").read_value() == ["unknown"]
        assert await node(ua_c, last + "UnknownCount").read_value() == 1
        assert await node(ua_c, last + "BubbleCount").read_value() == 0
        assert await node(ua_c, last + "OpticsMeasured").read_value() is False
        assert math.isnan(await node(ua_c, last + "FocalLength_mm").read_value())
        _handle, result, err = await mv.call("ResultManagement", "GetResultById",
                                             args=(ua.ResultIdDataType(Id=job_rest),
                                                   ua.Variant(0, ua.VariantType.Int32)))
        assert (result.JobId.Id, result.PartId.Id, err) == (job_rest, "part-rest", 0)
        assert verdict(result.ResultContent)["Verdict"] == "NOK"
        last = await mv.child("ResultManagement", "Results")
        last = await last.get_children()
        value = await last[0].read_value()
        assert value.JobId.Id == job_rest
        complete, count, _, listed, err = await mv.call(
            "ResultManagement", "GetResultListFiltered",
            args=(ua.Variant(0, ua.VariantType.Int32), NONE, ua.PartIdDataType(Id="part-ua"),
                  NONE, NONE, NONE, NONE, NONE, NONE, ua.Variant(10, ua.VariantType.UInt32),
                  ua.Variant(0, ua.VariantType.UInt32), ua.Variant(0, ua.VariantType.Int32)))
        assert [x.JobId.Id for x in listed] == [job.Id] and complete and count == 1

        # Unprepare: the last prepared recipe gone → Initialized, on REST too.
        await mv.call("RecipeManagement", "UnprepareRecipe", args=mv.recipe_args("fake"))
        assert (await rest.get("/api/v1/system")).json()["state"] == "Initialized"
        with pytest.raises(UaStatusCodeError) as err:
            await mv.call("VisionStateMachine", "AutomaticModeStateMachine", "StartSingleJob",
                          args=mv.start_args("p", "fake"))
        assert err.value.code == ua.StatusCodes.BadInvalidState
        text = await node(ua_c, STATION + "LastMethodError").read_value()
        assert "cannot run job in state Initialized" in text and "/api/" not in text


def test_nodeset_is_the_official_file():
    text = NODESET.read_text(encoding="utf-8")
    assert 'ModelUri="http://opcfoundation.org/UA/MachineVision" Version="1.0.0"' in text
    assert "OPC Foundation MIT License 1.00" in text
    assert (NODESET.parent / "LICENSE.txt").is_file()
    assert "a2d4ae8b337ff9f014878fc88f9b6acda0ff3674" in (
        NODESET.parent / "README.md").read_text()


async def test_system_state_follows_readiness_without_an_event(mock_settings, line_station):
    """issue 25 item 9: SystemState changed after warm-up although no job has run."""
    async with line_station(mock_settings(**LINE_CFG)) as (rest, station, line, certs), \
            ua_client(line.opcua.endpoint, certs, password=LINE_TOKEN) as ua_c:
        mv = await Spec(ua_c).find()
        await rest.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})

        async def is_(value):
            return await mv.system_state() == value

        await until(lambda: is_(2))  # SBY: ready for a job
        station.rig.ready = False  # the kernels warming: no event says so
        await until(lambda: is_(4))
        desc = (await (await mv.child("SystemState")).read_value()).StateDescription
        assert "warming" in desc
        station.rig.ready = True
        await until(lambda: is_(2))
        assert await node(ua_c, STATION + "Ready").read_value() is True


async def test_continuous_stop_and_abort(mock_settings, line_station):
    async with line_station(mock_settings(**LINE_CFG)) as (rest, station, line, certs), \
            ua_client(line.opcua.endpoint, certs, password=LINE_TOKEN) as ua_c:
        mv = await Spec(ua_c).find()
        await rest.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        handler = Events()
        await subscribe_results(ua_c, handler)
        auto = ("VisionStateMachine", "AutomaticModeStateMachine")
        cause = (ua.Variant(0, ua.VariantType.Int32), "")
        await mv.call(*auto, "StartContinuous", args=mv.start_args("c", "fake"))
        assert station.sm.state.value == "ContinuousExecution"
        assert await mv.state(*auto) == "ContinuousExecution"
        for _ in range(3):
            assert (await handler.next()).PartId.Id.startswith("c-")
        await mv.call(*auto, "Stop", args=cause)
        await station.wait_idle()
        assert station.sm.state.value == "Ready"
        await mv.call(*auto, "StartContinuous", args=mv.start_args("d", "fake"))
        await handler.next()
        assert await mv.call(*auto, "Abort", args=cause) == 0
        await station.wait_idle()
        assert (await rest.get("/api/v1/system")).json()["state"] == "Ready"
        # Halt and Reset of the VisionStateMachine.
        await mv.call("VisionStateMachine", "Halt", args=cause)
        assert await mv.state("VisionStateMachine") == "Halted"
        assert await mv.system_state() == 4
        await mv.call("VisionStateMachine", "Reset", args=cause)
        assert station.sm.state.value == "Ready"


async def test_security_roles_and_bad_input(mock_settings, line_station, tmp_path):
    async with line_station(mock_settings(**LINE_CFG)) as (rest, station, line, certs):
        ep = line.opcua.endpoint
        # Only Basic256Sha256 Sign&Encrypt endpoints, no anonymous token.
        async with ua_client(ep, certs, password=OPERATOR_TOKEN) as ua_c:
            mv = await Spec(ua_c).find()
            eps = await ua_c.get_endpoints()
            assert {(e.SecurityPolicyUri.rsplit("#", 1)[-1], e.SecurityMode) for e in eps} == {
                ("Basic256Sha256", ua.MessageSecurityMode.SignAndEncrypt)}
            kinds = {t.TokenType for e in eps for t in e.UserIdentityTokens}
            assert ua.UserTokenType.Anonymous not in kinds
            # Operator may list recipes, not start jobs or halt.
            out = await mv.call("RecipeManagement", "GetRecipeListFiltered",
                                args=(NONE, NONE, ua.Variant(2, ua.VariantType.Int32),
                                      ua.Variant(0, ua.VariantType.UInt32),
                                      ua.Variant(0, ua.VariantType.UInt32),
                                      ua.Variant(0, ua.VariantType.Int32)))
            assert [r.Id for r in out[3]] == ["fake"]
            with pytest.raises(BadUserAccessDenied):
                await mv.call("VisionStateMachine", "AutomaticModeStateMachine",
                              "StartSingleJob", args=mv.start_args("p", "fake"))
            with pytest.raises(BadUserAccessDenied):
                await mv.call("VisionStateMachine", "Halt",
                              args=(ua.Variant(0, ua.VariantType.Int32), ""))
            assert "needs 'line'" in await node(ua_c, STATION + "LastMethodError").read_value()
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
            mv = await Spec(ua_c).find()
            await rest.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
            start = ("VisionStateMachine", "AutomaticModeStateMachine", "StartSingleJob")
            cases = [(mv.start_args("x" * 201, "fake"), ua.StatusCodes.BadInvalidArgument),
                     ((NONE, 42, ua.RecipeIdExternalDataType(Id="fake"), NONE, NO_PARAMETERS),
                      ua.StatusCodes.BadInvalidArgument),
                     (mv.start_args("p", "nope"), ua.StatusCodes.BadNotFound),
                     (mv.start_args("p"), ua.StatusCodes.BadInvalidArgument)]  # none selected
            for args, code in cases:
                with pytest.raises(UaStatusCodeError) as err:
                    await mv.call(*start, args=args)
                assert err.value.code == code, args
            with pytest.raises(UaStatusCodeError) as err:
                await mv.call(*start, args=(NONE,))
            assert err.value.code == ua.StatusCodes.BadArgumentsMissing
            with pytest.raises(UaStatusCodeError):
                await (await mv.child("VisionStateMachine", "CurrentState")).write_value(
                    ua.LocalizedText("Error"))
            assert await node(ua_c, STATION + "StationState").read_value() == "Ready"
            # The flat view's SelectRecipe: jobs that name no recipe use it.
            await call(ua_c, STATION + "SelectRecipe", "fake")
            job, _ = await mv.call(*start, args=mv.start_args("sel"))
            assert (await wait_result(rest, job.Id))["recipe_id"] == "fake"
        items = (await rest.get("/api/v1/results")).json()["items"]
        assert [i["part_id"] for i in items] == ["sel"]


def test_last_method_error_says_opcua_not_rest():
    from drivers.errors import StationError

    def text(hint):
        return opcua_text(StationError("refused", device="jobs", hint=hint))

    assert text("POST /api/v1/recipes/lens-cmd/prepare first") == \
        "jobs: refused — call RecipeManagement.PrepareRecipe(lens-cmd) first"
    assert text("retry when /ready answers 200") == \
        "jobs: refused — retry when Station.Ready is true"
    assert text("GET /api/v1/tokens lists them") == "jobs: refused"
    assert text("ask an admin for a token (POST /api/v1/tokens)") == \
        "jobs: refused — ask an admin for a token"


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
        mv = await Spec(ua_c).find()

        async def prepared() -> list[str]:
            out = await mv.call("RecipeManagement", "GetRecipeListFiltered",
                                args=(NONE, NONE, ua.Variant(1, ua.VariantType.Int32),
                                      ua.Variant(0, ua.VariantType.UInt32),
                                      ua.Variant(0, ua.VariantType.UInt32),
                                      ua.Variant(0, ua.VariantType.Int32)))
            return [r.Id for r in out[3]]

        await rest.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        assert await prepared() == ["fake"]
        r = await rest.delete("/api/v1/recipes/fake/prepare")
        assert r.status_code == 200 and r.json()["is_prepared"] is False
        assert await prepared() == []
        assert (await rest.delete("/api/v1/recipes/nope/prepare")).status_code == 404
        audit = (await rest.get("/api/v1/audit", params={"target": "fake"})).json()["items"]
        assert audit[0]["action"] == "recipe.unprepare"

"""The station's OPC UA server: a ``VisionSystem`` object after OPC 40100-1.

Structure (namespace ``urn:lfinspect:station``, string node ids = the browse
path below Objects, e.g. ``ns=<idx>;s=VisionSystem.VisionStateMachine.Halt``)::

    VisionSystem
      VisionStateMachine   CurrentState, OperationalState, StationState, AllowedActions,
                           LastTransition; methods StartSingleJob, StartContinuous, Stop,
                           Abort, Halt, Reset
      RecipeManagement     Recipes, PreparedRecipes, SelectedRecipe, PrepareProgress;
                           methods GetRecipeList, PrepareRecipe, UnprepareRecipe, SelectRecipe
      ResultManagement     LastResult{ResultId, PartId, RecipeId, ResultState, Verdict,
                           DefectCount, Reason, SequenceNumber, Timestamp}; GetResultById
      SystemState          Mode, Ready, Devices, ActiveConditions, ConditionCount
      Diagnostics          LastMethodError
    events (emitted by VisionSystem): ResultReadyEventType, StationConditionEventType

Every method is a call on the same :class:`~station.runtime.Station` the REST
routes use (state machine, recipe book, job queue); every variable is updated
from the station's event bus, so OPC UA, REST and the dashboard see one state.

Security: only ``Basic256Sha256`` with ``SignAndEncrypt``; the server's
certificate is generated into ``var/opcua/`` on first start; client application
certificates must be in ``var/opcua/pki/trusted/`` (unknown ones are saved to
``pki/rejected/`` for an admin to move) unless ``opcua.trust_any_client``.
Users: user name + password where the password is a station bearer token (the
admin token, an ``auth.tokens`` entry or one from ``POST /api/v1/tokens``) — the
token's role (operator < line < admin) is the session's role; or an X509 user
certificate listed in ``opcua.certificate_roles``. Anonymous sessions are
refused unless ``opcua.allow_anonymous`` (then they are ``operator``).
Reading and browsing need a session; methods check the role: GetRecipeList and
GetResultById need operator, job and state methods line, recipe methods line
(PrepareRecipe/SelectRecipe) — the same roles the REST routes ask for.
"""

from __future__ import annotations

import contextlib
import contextvars
import datetime
import hashlib
import json
import logging
import socket
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

from asyncua import Server, ua
from asyncua.crypto import uacrypto
from asyncua.crypto.permission_rules import SimpleRoleRuleset, User, UserRole
from asyncua.crypto.truststore import TrustStore
from asyncua.crypto.validator import CertificateValidator, CertificateValidatorOptions
from asyncua.server.user_managers import UserManager

from drivers.errors import StationError
from station.auth import role_at_least
from station.errors import (
    ConflictError,
    InvalidRequestError,
    NotFoundError,
    QueueFullError,
    StateError,
)
from station.events import Event
from station.opcua.certs import ensure_certificate
from station.state import State

__all__ = ["APP_URI", "NS_URI", "OpcUaServer", "StationUser"]

log = logging.getLogger("station.opcua")

NS_URI = "urn:lfinspect:station"
APP_URI = "urn:lfinspect:station:opcua-server"

#: The session user of the request being served (set by the permission ruleset, which
#: asyncua calls for every request in the connection's task right before serving it).
_CURRENT_USER: contextvars.ContextVar[User | None] = contextvars.ContextVar(
    "opcua_user", default=None)

_MAX_ID = 64
_MAX_TEXT = 200


@dataclass
class StationUser(User):
    """An asyncua user with the station role (operator / line / admin) of its credentials."""

    station_role: str = "operator"


class _Ruleset(SimpleRoleRuleset):
    def check_validity(self, user, action_type_id, body):
        _CURRENT_USER.set(user)
        return super().check_validity(user, action_type_id, body)


class _Users(UserManager):
    """asyncua user manager: station tokens as passwords, mapped certificates, anonymous."""

    def __init__(self, station: Any) -> None:
        self.station = station
        self.cfg = station.settings.opcua

    def get_user(self, iserver, username=None, password=None, certificate=None):
        # asyncua passes the secure channel's client certificate with every activation
        # (or the X509 user token's one): user name + password, when given, decide.
        if username is not None or password is not None:
            return self._password_user(username, password)
        if certificate is not None:
            digest = hashlib.sha256(bytes(certificate)).hexdigest()
            role = self.cfg.certificate_roles.get(digest)
            if role is not None:
                return StationUser(role=UserRole.User, name=f"cert-{digest[:12]}",
                                   station_role=role)
        if self.cfg.allow_anonymous:
            return StationUser(role=UserRole.User, name="anonymous", station_role="operator")
        log.warning("OPC UA: rejected a session without user name/password or a mapped "
                    "certificate (anonymous is off)")
        return None

    def _password_user(self, username, password):
        if isinstance(password, bytes):
            password = password.decode("utf-8", "replace")
        if not password or len(password) > 512:
            return None
        try:
            # One failure budget for every OPC UA client (asyncua does not tell the peer
            # here): guessing tokens over OPC UA is throttled like it is over REST.
            role = self.station.auth.role_of(f"Bearer {password}", client="opcua")
        except StationError as exc:  # AuthError, or too many failures (429 on REST)
            log.warning("OPC UA: rejected user %r: %s", username, exc)
            return None
        name = (username or role)[:64]
        return StationUser(role=UserRole.User, name=name, station_role=role)


class _Validator:
    """Trust list check of client application certificates; rejected ones are kept."""

    def __init__(self, pki: Path) -> None:
        self.trusted, self.rejected = pki / "trusted", pki / "rejected"
        for d in (self.trusted, self.rejected):
            d.mkdir(parents=True, exist_ok=True)
        opts = (CertificateValidatorOptions.EXT_VALIDATION | CertificateValidatorOptions.TRUSTED
                | CertificateValidatorOptions.PEER_CLIENT)
        self._opts = opts
        self._validator: CertificateValidator | None = None

    async def _load(self) -> CertificateValidator:
        store = TrustStore([self.trusted], [])
        await store.load()
        return CertificateValidator(self._opts, store)

    async def __call__(self, cert, app_description) -> None:
        if self._validator is None:
            self._validator = await self._load()
        try:
            await self._validator(cert, app_description)
            return
        except ua.UaError:
            # The trust list may have grown since it was loaded (an admin moved a file).
            self._validator = await self._load()
        try:
            await self._validator(cert, app_description)
        except ua.UaError:
            der = uacrypto.der_from_x509(cert)
            name = hashlib.sha256(der).hexdigest()[:16]
            (self.rejected / f"{name}.der").write_bytes(der)
            log.warning("OPC UA: rejected client certificate %s (%s); move it from %s to %s "
                        "to trust it", name, app_description.ApplicationUri, self.rejected,
                        self.trusted)
            raise


def _status_for(exc: Exception) -> int:
    if isinstance(exc, StateError):
        return ua.StatusCodes.BadInvalidState
    if isinstance(exc, NotFoundError):
        return ua.StatusCodes.BadNotFound
    if isinstance(exc, QueueFullError):
        return ua.StatusCodes.BadTooManyOperations
    if isinstance(exc, InvalidRequestError):
        return ua.StatusCodes.BadInvalidArgument
    if isinstance(exc, ConflictError):
        return ua.StatusCodes.BadInvalidState
    return ua.StatusCodes.BadInternalError


def _arg(name: str, vtype: ua.VariantType, text: str, array: bool = False) -> ua.Argument:
    a = ua.Argument()
    a.Name = name
    a.DataType = ua.NodeId(ua.Int32(vtype.value))
    a.ValueRank = 1 if array else -1
    a.ArrayDimensions = [0] if array else []
    a.Description = ua.LocalizedText(text)
    return a


def _text(value: Any, what: str, *, max_len: int, required: bool) -> str:
    if value is None:
        value = ""
    if not isinstance(value, str):
        raise InvalidRequestError(f"{what} must be a String, got {type(value).__name__}",
                                  device="opcua")
    value = value.strip()
    if required and not value:
        raise InvalidRequestError(f"{what} is empty", device="opcua")
    if len(value) > max_len:
        raise InvalidRequestError(f"{what} is longer than {max_len} characters",
                                  device="opcua")
    return value


_TOP = {State.PREOPERATIONAL: "Preoperational", State.HALTED: "Halted", State.ERROR: "Error"}


class OpcUaServer:
    """The station's OPC UA server (start/stop from :class:`~station.lineio.LineInterfaces`)."""

    def __init__(self, station: Any, line: Any) -> None:
        self.station = station
        self.line = line
        self.cfg = station.settings.opcua
        self.server: Server | None = None
        self.idx = 0
        self.nodes: dict[str, Any] = {}
        self.sequence = 0
        self.port: int | None = None
        self.endpoint = self.cfg.endpoint
        self.cert_path: Path | None = None

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        var = Path(self.station.settings.var_dir) / "opcua"
        url = urlparse(self.cfg.endpoint)
        host = url.hostname or "127.0.0.1"
        hosts = [h for h in (host, "localhost", socket.gethostname())
                 if h not in ("0.0.0.0", "::")]
        self.cert_path, key_path = ensure_certificate(
            var, name="station-server", app_uri=APP_URI, hosts=hosts)
        server = Server(user_manager=_Users(self.station))
        await server.init()
        server.set_endpoint(self.cfg.endpoint)
        server.set_server_name("lfinspect light-field inspection station")
        await server.set_application_uri(APP_URI)
        server.product_uri = "urn:lfinspect:station"
        server.manufacturer_name = "lfinspect"
        await server.load_certificate(str(self.cert_path))
        await server.load_private_key(str(key_path))
        server.set_security_policy([ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt],
                                   permission_ruleset=_Ruleset())
        tokens: list[type] = [ua.UserNameIdentityToken, ua.X509IdentityToken]
        if self.cfg.allow_anonymous:
            tokens.append(ua.AnonymousIdentityToken)
        server.set_identity_tokens(tokens)
        if not self.cfg.trust_any_client:
            server.set_certificate_validator(_Validator(var / "pki"))
        self.server = server
        await self._build()
        await server.start()
        listener = server.bserver._server if server.bserver is not None else None
        sockets = getattr(listener, "sockets", None) or []
        self.port = sockets[0].getsockname()[1] if sockets else url.port
        self.endpoint = f"opc.tcp://{host}:{self.port}"
        await self._refresh_all()
        log.info("OPC UA server on %s (Basic256Sha256 SignAndEncrypt)", self.endpoint)

    async def stop(self) -> None:
        if self.server is not None:
            server, self.server = self.server, None
            with contextlib.suppress(Exception):
                await server.stop()

    # ------------------------------------------------------------------ address space
    def _nid(self, path: str) -> ua.NodeId:
        return ua.NodeId(ua.String(path), ua.Int16(self.idx))

    def _q(self, name: str) -> ua.QualifiedName:
        return ua.QualifiedName(name, self.idx)

    async def _obj(self, parent, path: str):
        return await parent.add_object(self._nid(path), self._q(path.rsplit(".", 1)[-1]))

    async def _var(self, parent, path: str, value: Any, vtype: ua.VariantType) -> None:
        name = path.rsplit(".", 1)[-1]
        node = await parent.add_variable(self._nid(path), self._q(name),
                                         ua.Variant(value, vtype))
        self.nodes[path] = (node, vtype)

    async def _method(self, parent, path: str, needed: str,
                      fn: Callable[..., Awaitable[list[ua.Variant]]],
                      inputs: list[ua.Argument], outputs: list[ua.Argument],
                      text: str) -> None:
        name = path.rsplit(".", 1)[-1]
        n_in = len(inputs)

        async def call(parent_id, *args):
            user = _CURRENT_USER.get()
            role = getattr(user, "station_role", None)
            if role is None or not role_at_least(role, needed):
                await self._error(f"{name}: role {role!r} may not call it; it needs "
                                  f"{needed!r}")
                return ua.StatusCode(ua.StatusCodes.BadUserAccessDenied)
            if len(args) != n_in:
                await self._error(f"{name}: takes {n_in} arguments, got {len(args)}")
                return ua.StatusCode(ua.StatusCodes.BadArgumentsMissing if len(args) < n_in
                                     else ua.StatusCodes.BadTooManyArguments)
            who = f"{role}:opcua:{getattr(user, 'name', None) or 'client'}"
            try:
                return await fn(who, *[a.Value if isinstance(a, ua.Variant) else a
                                       for a in args])
            except StationError as exc:
                await self._error(f"{name}: {exc}")
                return ua.StatusCode(_status_for(exc))

        node = await parent.add_method(self._nid(path), self._q(name), call, inputs, outputs)
        await node.write_attribute(ua.AttributeIds.Description,
                                   ua.DataValue(ua.Variant(ua.LocalizedText(text))))

    async def _build(self) -> None:
        srv = self.server
        assert srv is not None
        self.idx = await srv.register_namespace(NS_URI)
        V = ua.VariantType
        objects = srv.nodes.objects
        vs = await self._obj(objects, "VisionSystem")
        self.vision_system = vs

        sm = await self._obj(vs, "VisionSystem.VisionStateMachine")
        p = "VisionSystem.VisionStateMachine."
        await self._var(sm, p + "CurrentState", "Preoperational", V.String)
        await self._var(sm, p + "OperationalState", "", V.String)
        await self._var(sm, p + "StationState", "Preoperational", V.String)
        await self._var(sm, p + "AllowedActions", [], V.String)
        await self._var(sm, p + "LastTransition", "", V.String)
        S = V.String
        await self._method(sm, p + "StartSingleJob", "line", self._start_single_job,
                           [_arg("RecipeId", S, "recipe; empty: the selected recipe"),
                            _arg("PartId", S, "part id; empty: one is generated"),
                            _arg("MeasId", S, "measurement id (optional)")],
                           [_arg("JobId", S, "the job (= result id)")],
                           "Queue one inspection (REST POST /api/v1/jobs).")
        await self._method(sm, p + "StartContinuous", "line", self._start_continuous,
                           [_arg("RecipeId", S, "recipe; empty: the selected recipe"),
                            _arg("PartPrefix", S, "part id prefix; empty: 'cont'")], [],
                           "Enter ContinuousExecution (REST POST /api/v1/system/continuous).")
        await self._method(sm, p + "Stop", "line", self._stop, [], [],
                           "Leave ContinuousExecution (REST DELETE /api/v1/system/continuous).")
        await self._method(sm, p + "Abort", "line", self._abort, [],
                           [_arg("AbortedJobs", V.UInt32, "queued jobs ended Aborted")],
                           "Stop continuous mode and abort queued jobs; the part in "
                           "acquisition or processing is finished.")
        await self._method(sm, p + "Halt", "line", self._halt, [], [],
                           "Halt: devices safe (laser off), pending jobs aborted.")
        await self._method(sm, p + "Reset", "line", self._reset, [], [],
                           "Leave Error/Halted once the faulted devices answer again.")

        rm = await self._obj(vs, "VisionSystem.RecipeManagement")
        p = "VisionSystem.RecipeManagement."
        await self._var(rm, p + "Recipes", [], V.String)
        await self._var(rm, p + "PreparedRecipes", [], V.String)
        await self._var(rm, p + "SelectedRecipe", "", V.String)
        await self._var(rm, p + "PrepareProgress", "", V.String)
        rid = _arg("RecipeId", S, "recipe id")
        await self._method(rm, p + "GetRecipeList", "operator", self._get_recipe_list, [],
                           [_arg("RecipeIds", S, "every recipe", array=True),
                            _arg("IsPrepared", V.Boolean, "per recipe", array=True)],
                           "Every recipe and whether it is prepared.")
        await self._method(rm, p + "PrepareRecipe", "line", self._prepare, [rid],
                           [_arg("IsCompleted", V.Boolean, "false: teaching runs; watch "
                                 "PreparedRecipes / PrepareProgress")],
                           "Teach the recipe (REST POST /api/v1/recipes/{id}/prepare).")
        await self._method(rm, p + "UnprepareRecipe", "line", self._unprepare, [rid], [],
                           "Forget what the recipe was taught.")
        await self._method(rm, p + "SelectRecipe", "line", self._select, [rid], [],
                           "Select the recipe for jobs that name none (OPC UA, PLC).")

        res = await self._obj(vs, "VisionSystem.ResultManagement")
        last = await self._obj(res, "VisionSystem.ResultManagement.LastResult")
        p = "VisionSystem.ResultManagement.LastResult."
        for name, default, vt in (("ResultId", "", S), ("PartId", "", S), ("RecipeId", "", S),
                                  ("ResultState", "", S), ("Verdict", "", S),
                                  ("DefectCount", 0, V.UInt32), ("Reason", "", S),
                                  ("SequenceNumber", 0, V.UInt32),
                                  ("Timestamp", datetime.datetime(1970, 1, 1, tzinfo=datetime.UTC),
                                   V.DateTime)):
            await self._var(last, p + name, default, vt)
        await self._method(res, "VisionSystem.ResultManagement.GetResultById", "operator",
                           self._get_result,
                           [_arg("ResultId", S, "job id")],
                           [_arg("ResultState", S, "Processing, Completed, Failed, Aborted"),
                            _arg("Verdict", S, "OK, NOK or empty"),
                            _arg("DefectCount", V.UInt32, "defects found"),
                            _arg("ResultJson", S, "the REST result as JSON")],
                           "One result (REST GET /api/v1/results/{id}).")

        ss = await self._obj(vs, "VisionSystem.SystemState")
        p = "VisionSystem.SystemState."
        await self._var(ss, p + "Mode", self.station.settings.mode, S)
        await self._var(ss, p + "Ready", False, V.Boolean)
        await self._var(ss, p + "Devices", [], S)
        await self._var(ss, p + "ActiveConditions", [], S)
        await self._var(ss, p + "ConditionCount", 0, V.UInt32)
        diag = await self._obj(vs, "VisionSystem.Diagnostics")
        await self._var(diag, "VisionSystem.Diagnostics.LastMethodError", "", S)

        self.result_type = await srv.create_custom_event_type(
            self.idx, "ResultReadyEventType",
            ua.ObjectIds.BaseEventType,
            [("ResultId", V.String), ("PartId", V.String), ("RecipeId", V.String),
             ("ResultState", V.String), ("Verdict", V.String), ("DefectCount", V.UInt32),
             ("Reason", V.String), ("SequenceNumber", V.UInt32)])
        self.condition_type = await srv.create_custom_event_type(
            self.idx, "StationConditionEventType",
            ua.ObjectIds.BaseEventType,
            [("Code", V.String), ("Device", V.String), ("Text", V.String)])
        self.result_events = await srv.get_event_generator(self.result_type, vs)
        self.condition_events = await srv.get_event_generator(self.condition_type, vs)

    # ------------------------------------------------------------------ variables
    async def _set(self, path: str, value: Any) -> None:
        node, vtype = self.nodes[path]
        await node.write_value(ua.Variant(value, vtype))

    async def _error(self, text: str) -> None:
        log.info("OPC UA method refused: %s", text)
        await self._set("VisionSystem.Diagnostics.LastMethodError", text[:1000])

    async def _refresh_state(self) -> None:
        st = self.station
        state = st.sm.state
        p = "VisionSystem.VisionStateMachine."
        await self._set(p + "CurrentState", _TOP.get(state, "Operational"))
        await self._set(p + "OperationalState", state.value if state.operational else "")
        await self._set(p + "StationState", state.value)
        await self._set(p + "AllowedActions", sorted(a for a in _ALLOWED if st.sm.allowed(a)))
        p = "VisionSystem.SystemState."
        await self._set(p + "Ready", bool(st.ready))
        await self._set(p + "Devices", sorted(st.devices))
        conds = [f"{c.device or 'station'}/{c.code}: {c.text}" for c in st.sm.conditions]
        await self._set(p + "ActiveConditions", conds)
        await self._set(p + "ConditionCount", len(conds))

    async def _refresh_recipes(self) -> None:
        book = self.station.book
        ids = sorted(book.recipes)
        p = "VisionSystem.RecipeManagement."
        await self._set(p + "Recipes", ids)
        await self._set(p + "PreparedRecipes", [r for r in ids if book.is_prepared(r)])
        await self._set(p + "SelectedRecipe", self.line.selected_recipe or "")
        prog = [f"{r}: {v.get('state')}" + (f" {v['done']}/{v['total']}" if "done" in v
                                             and v.get("state") == "preparing" else "")
                + (f" ({v['error']})" if v.get("error") else "")
                for r, v in sorted(book.progress.items())]
        await self._set(p + "PrepareProgress", "; ".join(prog)[:2000])

    async def _refresh_all(self) -> None:
        await self._refresh_state()
        await self._refresh_recipes()

    # ------------------------------------------------------------------ bus → address space
    async def on_selected(self, recipe_id: str | None) -> None:
        await self._set("VisionSystem.RecipeManagement.SelectedRecipe", recipe_id or "")

    async def on_event(self, event: Event, result: dict[str, Any] | None) -> None:
        if self.server is None:
            return
        t = event.type
        if t == "StateChanged":
            d = event.data
            await self._set("VisionSystem.VisionStateMachine.LastTransition",
                            f"{d.get('old')} -> {d.get('new')}: {d.get('reason', '')}"[:1000])
            await self._refresh_state()
        elif t == "ConditionRaised":
            await self._refresh_state()
            ev = self.condition_events.event
            ev.Code = str(event.data.get("code", ""))
            ev.Device = str(event.data.get("device") or "station")
            ev.Text = str(event.data.get("text", ""))[:1000]
            ev.Severity = 800
            await self.condition_events.trigger(message=f"{ev.Device}: {ev.Text}"[:1000])
        elif t.startswith("Recipe"):
            await self._refresh_recipes()
            await self._refresh_state()
        elif t == "ResultReady":
            await self._result_ready(event, result)

    async def _result_ready(self, event: Event, result: dict[str, Any] | None) -> None:
        d = event.data
        content = (result or {}).get("content") or {}
        recipe = (content.get("recipe") or {}).get("id") or (result or {}).get("recipe_id") or ""
        self.sequence = (self.sequence + 1) & 0xFFFFFFFF
        values = {
            "ResultId": d["job_id"], "PartId": str(d.get("part_id") or ""),
            "RecipeId": str(recipe), "ResultState": str(d.get("result_state") or ""),
            "Verdict": str(d.get("verdict") or ""),
            "DefectCount": len(content.get("defects") or []),
            "Reason": str(d.get("reason") or "")[:1000], "SequenceNumber": self.sequence,
        }
        p = "VisionSystem.ResultManagement.LastResult."
        for k, v in values.items():
            await self._set(p + k, v)
        await self._set(p + "Timestamp", datetime.datetime.fromtimestamp(event.ts, datetime.UTC))
        ev = self.result_events.event
        for k, v in values.items():
            setattr(ev, k, v)
        ev.Severity = 100 if values["Verdict"] == "OK" else 500
        await self.result_events.trigger(
            message=f"{values['PartId']}: {values['Verdict'] or values['ResultState']}")

    # ------------------------------------------------------------------ methods
    def _recipe_or_selected(self, value: Any) -> str:
        rid = _text(value, "RecipeId", max_len=_MAX_ID, required=False)
        rid = rid or (self.line.selected_recipe or "")
        if not rid:
            raise InvalidRequestError("no RecipeId given and no recipe selected",
                                      device="opcua", hint="call SelectRecipe or pass one")
        return rid

    async def _start_single_job(self, who, recipe_id, part_id, meas_id):
        rid = self._recipe_or_selected(recipe_id)
        part = _text(part_id, "PartId", max_len=_MAX_TEXT, required=False)
        meas = _text(meas_id, "MeasId", max_len=_MAX_TEXT, required=False)
        body: dict[str, Any] = {"part_id": part or f"opcua-{self.sequence + 1}",
                                "recipe_id": rid}
        if meas:
            body["meas_id"] = meas
        job_id, _ = await self.station.submit(body, idempotency_key=None, who=who)
        return [ua.Variant(job_id, ua.VariantType.String)]

    async def _start_continuous(self, who, recipe_id, prefix):
        rid = self._recipe_or_selected(recipe_id)
        pre = _text(prefix, "PartPrefix", max_len=64, required=False) or "cont"
        await self.station.start_continuous(rid, pre, who)
        return []

    async def _stop(self, who):
        await self.station.stop_continuous(who)
        return []

    async def _abort(self, who):
        n = await self.station.abort(who)
        return [ua.Variant(n, ua.VariantType.UInt32)]

    async def _halt(self, who):
        await self.station.halt(who)
        return []

    async def _reset(self, who):
        await self.station.reset(who)
        return []

    async def _get_recipe_list(self, who):
        book = self.station.book
        ids = sorted(book.recipes)
        return [ua.Variant(ids, ua.VariantType.String),
                ua.Variant([book.is_prepared(r) for r in ids], ua.VariantType.Boolean)]

    async def _prepare(self, who, recipe_id):
        rid = _text(recipe_id, "RecipeId", max_len=_MAX_ID, required=True)
        await self.station.prepare(rid, who)
        await self._refresh_recipes()
        return [ua.Variant(False, ua.VariantType.Boolean)]

    async def _unprepare(self, who, recipe_id):
        rid = _text(recipe_id, "RecipeId", max_len=_MAX_ID, required=True)
        await self.station.unprepare(rid, who)
        return []

    async def _select(self, who, recipe_id):
        rid = _text(recipe_id, "RecipeId", max_len=_MAX_ID, required=True)
        await self.line.select(rid)
        return []

    async def _get_result(self, who, result_id):
        jid = _text(result_id, "ResultId", max_len=_MAX_ID, required=True)
        r = await self.station.result(jid)
        content = r.get("content") or {}
        return [ua.Variant(str(r.get("result_state") or ""), ua.VariantType.String),
                ua.Variant(str(content.get("verdict") or ""), ua.VariantType.String),
                ua.Variant(len(content.get("defects") or []), ua.VariantType.UInt32),
                ua.Variant(json.dumps(r, default=str)[:1_000_000], ua.VariantType.String)]


#: Station actions listed in AllowedActions (the REST ``allowed_actions`` names).
_ALLOWED = ("prepare", "run_job", "start_continuous", "stop_continuous", "abort", "halt",
            "reset")


"""The OPC UA methods' handlers, with OPC 40100-1's signatures: checked arguments in, one
:class:`~station.runtime.Station` call, the spec's outputs (``Error`` = 0) or a status code out.

Every handler is wrapped by :meth:`Methods.guarded`, which is what asyncua calls: it checks
the session user's station role *now* (:meth:`~station.line.opcua.security.SessionUsers.
current_role`: a revoked or expired token is refused on its next call and its session
closed), the argument count, unwraps the variants, and turns a refusal — the station's own
:class:`~drivers.errors.StationError` — into its status code, with the message (REST hints
said in OPC UA terms) in ``Station.LastMethodError``. The handlers hold no station logic:
they are the calls the REST routes make, with the same roles (GetRecipeListFiltered and the
result methods: operator; job, state, recipe and safety methods: line).
"""

from __future__ import annotations

import asyncio
import re
from collections.abc import Awaitable, Callable
from typing import Any

from asyncua import ua

from drivers.errors import StationError
from station.auth import role_at_least
from station.errors import (
    ConflictError,
    InvalidRequestError,
    NotFoundError,
    QueueFullError,
    StateError,
)
from station.line.opcua import spec
from station.line.opcua.security import current_user

__all__ = ["Methods", "opcua_text"]

_MAX_ID = 64
_MAX_TEXT = 200
_MAX_LIST = 100
_MAX_WAIT_S = 30.0

#: A refusal's status code, by the station's exception class (first match).
_STATUS = ((StateError, ua.StatusCodes.BadInvalidState),
           (NotFoundError, ua.StatusCodes.BadNotFound),
           (QueueFullError, ua.StatusCodes.BadTooManyOperations),
           (InvalidRequestError, ua.StatusCodes.BadInvalidArgument),
           (ConflictError, ua.StatusCodes.BadInvalidState))

#: REST hints said the OPC UA way; a hint that still names an HTTP route is left out.
_HINTS = ((re.compile(r"POST /api/v1/recipes/([^/\s]+)/prepare"),
           r"call RecipeManagement.PrepareRecipe(\1)"),
          (re.compile(r"POST /api/v1/system/reset"), "call VisionStateMachine.Reset"),
          (re.compile(r"when /ready answers 200"), "when Station.Ready is true"),
          (re.compile(r"wait for (\w+), then"), r"wait for \1 (an event), then"),
          (re.compile(r"(ask an admin for a token) \((?:GET|POST) /api/v1/tokens\)"), r"\1"))
_HTTP = re.compile(r"\b(?:GET|POST|PUT|PATCH|DELETE)\s+/|/api/|/ready\b|/health\b")


def opcua_text(exc: StationError) -> str:
    """The refusal's text for ``LastMethodError``: the message, the hint in OPC UA terms
    (never a REST route an OPC UA client cannot call)."""
    text = f"{exc.device}: {exc.message}" if exc.device else exc.message
    hint = exc.hint or ""
    for pattern, repl in _HINTS:
        hint = pattern.sub(repl, hint)
    if hint and not _HTTP.search(hint):
        text = f"{text} — {hint}"
    return text


def _status_for(exc: Exception) -> int:
    for cls, code in _STATUS:
        if isinstance(exc, cls):
            return code
    return ua.StatusCodes.BadInternalError


def _bad(text: str) -> InvalidRequestError:
    return InvalidRequestError(text, device="opcua")


def _id(value: Any, what: str, *, max_len: int = _MAX_ID, required: bool = False) -> str:
    """The ``Id`` of a spec id structure (``PartIdDataType`` …); a plain String is accepted
    too (clients without structure support)."""
    if value is None:
        value = ""
    elif not isinstance(value, str):
        if not hasattr(value, "Id"):
            raise _bad(f"{what} must be a {what}DataType (or a String), got "
                       f"{type(value).__name__}")
        value = value.Id or ""
    if not isinstance(value, str):
        raise _bad(f"{what}.Id must be a String")
    value = value.strip()
    if required and not value:
        raise _bad(f"{what} is empty")
    if len(value) > max_len:
        raise _bad(f"{what} is longer than {max_len} characters")
    return value


def _uint(value: Any, what: str, default: int, bound: int) -> int:
    if value is None or value == 0:
        return default
    if not isinstance(value, int) or value < 0:
        raise _bad(f"{what} must be a non-negative integer")
    return min(value, bound)


def _ok(*outputs: ua.Variant) -> list[ua.Variant]:
    return [*outputs, ua.Variant(0, ua.VariantType.Int32)]  # Error: 0 = OK


class Methods:
    """The handlers of the instance's methods (the address space binds them)."""

    def __init__(self, station: Any, line: Any, publisher: Any, users: Any = None) -> None:
        self.station = station
        self.line = line
        #: :class:`station.line.opcua.publish.Publisher`: LastMethodError, recipes, results.
        self.publisher = publisher
        #: :class:`station.line.opcua.security.SessionUsers` (the per-call role check).
        self.users = users
        #: ``await on_invalid(user, why)``: close the sessions of a user whose token is gone.
        self.on_invalid: Callable[[Any, str], Awaitable[Any]] | None = None

    def guarded(self, name: str, needed: str, fn: Callable[..., Awaitable[list[ua.Variant]]],
                n_in: int) -> Callable[..., Awaitable[Any]]:
        """The asyncua callback of method ``name``: role ``needed``, ``n_in`` arguments."""

        async def call(parent_id, *args):
            user = current_user()
            role = (await self.users.current_role(user) if self.users is not None
                    else getattr(user, "station_role", None))
            if role is None and user is not None and self.on_invalid is not None:
                await self.on_invalid(user, f"{name} called with a revoked or expired token")
            if role is None or not role_at_least(role, needed):
                await self.publisher.error(
                    f"{name}: role {role!r} may not call it; it needs {needed!r}" if role
                    else f"{name}: the session's token is no longer valid (revoked or "
                         "expired); the session is closed")
                return ua.StatusCode(ua.StatusCodes.BadUserAccessDenied)
            if len(args) != n_in:
                await self.publisher.error(f"{name}: takes {n_in} arguments, got {len(args)}")
                return ua.StatusCode(ua.StatusCodes.BadArgumentsMissing if len(args) < n_in
                                     else ua.StatusCodes.BadTooManyArguments)
            who = f"{role}:opcua:{getattr(user, 'name', None) or 'client'}"
            try:
                return await fn(who, *[a.Value if isinstance(a, ua.Variant) else a
                                       for a in args])
            except StationError as exc:
                await self.publisher.error(f"{name}: {opcua_text(exc)}")
                return ua.StatusCode(_status_for(exc))

        return call

    def _recipe_or_selected(self, recipe: Any, product: Any) -> str:
        rid = _id(recipe, "RecipeId") or (self.line.selected_recipe or "")
        if _id(product, "ProductId") and not _id(recipe, "RecipeId"):
            raise _bad("ProductId: products are not linked to recipes on this station; "
                       "pass RecipeId")
        if not rid:
            raise InvalidRequestError("no RecipeId given and no recipe selected",
                                      device="opcua",
                                      hint="pass RecipeId or call Station.SelectRecipe")
        return rid

    @staticmethod
    def _no_parameters(parameters: Any) -> None:
        if parameters:
            raise _bad("Parameters: this station takes no job parameters (pass none)")

    # ------------------------------------------------------------------ VisionStateMachine
    async def start_single_job(self, who, meas_id, part_id, recipe_id, product_id, parameters):
        rid = self._recipe_or_selected(recipe_id, product_id)
        self._no_parameters(parameters)
        part = _id(part_id, "PartId", max_len=_MAX_TEXT)
        meas = _id(meas_id, "MeasId", max_len=_MAX_TEXT)
        body: dict[str, Any] = {"part_id": part or f"opcua-{self.publisher.sequence + 1}",
                                "recipe_id": rid}
        if meas:
            body["meas_id"] = meas
        job_id, _ = await self.station.submit(body, idempotency_key=None, who=who)
        return _ok(ua.Variant(spec.ident("JobIdDataType", job_id)))

    async def start_continuous(self, who, meas_id, part_id, recipe_id, product_id, parameters):
        rid = self._recipe_or_selected(recipe_id, product_id)
        self._no_parameters(parameters)
        prefix = _id(part_id, "PartId") or "cont"
        _id(meas_id, "MeasId", max_len=_MAX_TEXT)
        await self.station.start_continuous(rid, prefix, who)
        return _ok(ua.Variant(spec.ident("JobIdDataType", f"continuous:{prefix}")))

    async def stop(self, who, cause, description):
        await self.station.stop_continuous(who)
        return _ok()

    async def abort(self, who, cause, description):
        await self.station.abort(who)
        return _ok()

    async def halt(self, who, cause, description):
        await self.station.halt(who)
        return _ok()

    async def reset(self, who, cause, description):
        await self.station.reset(who)
        return _ok()

    # ------------------------------------------------------------------ RecipeManagement
    def _internal(self, rid: str) -> Any:
        recipe = self.station.book.get(rid)
        return spec.ident("RecipeIdInternalDataType", rid,
                          Version=str(getattr(recipe, "version", "") or "") or None)

    async def get_recipe_list(self, who, external_id, product_id, is_prepared, max_results,
                              start_index, timeout_ms):
        book = self.station.book
        want = _id(external_id, "ExternalId")
        prepared = int(is_prepared or 0) if not hasattr(is_prepared, "value") \
            else int(is_prepared.value)
        ids = [r for r in sorted(book.recipes) if not want or r == want]
        if prepared in (0, 1):  # TriStateBooleanDataType: FALSE 0, TRUE 1, DONTCARE 2
            ids = [r for r in ids if book.is_prepared(r) == bool(prepared)]
        start = _uint(start_index, "StartIndex", 0, 1_000_000)
        n = _uint(max_results, "MaxResults", _MAX_LIST, _MAX_LIST)
        page = ids[start:start + n]
        return _ok(ua.Variant(start + n >= len(ids), ua.VariantType.Boolean),
                   ua.Variant(len(ids), ua.VariantType.UInt32),
                   ua.Variant(0, ua.VariantType.UInt32),
                   ua.Variant([self._internal(r) for r in page],
                              ua.VariantType.ExtensionObject))

    def _recipe_arg(self, external_id: Any, internal_id: Any) -> str:
        rid = _id(external_id, "ExternalId") or _id(internal_id, "InternalIdIn")
        if not rid:
            raise _bad("ExternalId and InternalIdIn are both empty")
        return rid

    async def prepare(self, who, external_id, internal_id):
        rid = self._recipe_arg(external_id, internal_id)
        task = await self.station.prepare(rid, who)
        await self.publisher.refresh_recipes()
        done = bool(getattr(task, "done", lambda: False)())
        return [ua.Variant(self._internal(rid)), ua.Variant(done, ua.VariantType.Boolean),
                ua.Variant(0, ua.VariantType.Int32)]

    async def unprepare(self, who, external_id, internal_id):
        rid = self._recipe_arg(external_id, internal_id)
        await self.station.unprepare(rid, who)
        return _ok(ua.Variant(self._internal(rid)))

    async def select(self, who, recipe_id):
        rid = _id(recipe_id, "RecipeId", required=True)
        await self.line.select(rid)
        return []

    # ------------------------------------------------------------------ ResultManagement
    async def _result(self, result_id: Any, timeout_ms: Any) -> dict[str, Any]:
        jid = _id(result_id, "ResultId", required=True)
        r = await self.station.result(jid)
        wait_s = min(max(int(timeout_ms or 0), 0) / 1000.0, _MAX_WAIT_S)
        loop = asyncio.get_running_loop()
        end = loop.time() + wait_s
        while r.get("result_state") == "Processing" and loop.time() < end:
            await asyncio.sleep(0.05)
            r = await self.station.result(jid)
        return r

    async def get_result(self, who, result_id, timeout_ms):
        r = await self._result(result_id, timeout_ms)
        return _ok(ua.Variant(0, ua.VariantType.UInt32), ua.Variant(self.publisher.spec_result(r)))

    async def get_result_components(self, who, result_id, timeout_ms):
        d = self.publisher.spec_result(await self._result(result_id, timeout_ms))
        V = ua.VariantType
        return _ok(ua.Variant(False, V.Boolean), ua.Variant(0, V.UInt32),
                   ua.Variant(d.IsPartial, V.Boolean), ua.Variant(d.IsSimulated, V.Boolean),
                   ua.Variant(d.ResultState, V.Int32), ua.Variant(d.MeasId),
                   ua.Variant(d.PartId), ua.Variant(d.ExternalRecipeId),
                   ua.Variant(d.InternalRecipeId), ua.Variant(d.ProductId),
                   ua.Variant(d.ExternalConfigurationId), ua.Variant(d.InternalConfigurationId),
                   ua.Variant(d.JobId), ua.Variant(d.CreationTime, V.DateTime),
                   ua.Variant(d.ProcessingTimes),
                   ua.Variant(d.ResultContent or [], V.Variant))

    async def get_result_list(self, who, result_state, meas_id, part_id, external_recipe,
                              internal_recipe, external_config, internal_config, product_id,
                              job_id, max_results, start_index, timeout_ms):
        part = _id(part_id, "PartId", max_len=_MAX_TEXT)
        recipe = _id(external_recipe, "ExternalRecipeId") or _id(internal_recipe,
                                                                 "InternalRecipeId")
        meas, job = _id(meas_id, "MeasId", max_len=_MAX_TEXT), _id(job_id, "JobId")
        state = int(result_state or 0)
        start = _uint(start_index, "StartIndex", 0, 400)
        n = _uint(max_results, "MaxResults", _MAX_LIST, _MAX_LIST)
        page = await self.station.results.page(limit=start + n + 1, part_id=part or None,
                                               recipe_id=recipe or None)
        items = [r for r in page["items"]
                 if (not state or spec.RESULT_STATE.get(r.get("result_state")) == state)
                 and (not meas or r.get("meas_id") == meas)
                 and (not job or r.get("job_id") == job)]
        chosen = items[start:start + n]
        return _ok(ua.Variant(len(items) <= start + n, ua.VariantType.Boolean),
                   ua.Variant(len(chosen), ua.VariantType.UInt32),
                   ua.Variant(0, ua.VariantType.UInt32),
                   ua.Variant([self.publisher.spec_result(r) for r in chosen],
                              ua.VariantType.ExtensionObject))

    # ------------------------------------------------------------------ SafetyStateManagement
    async def report_safety(self, who, triggered, information):
        if not isinstance(triggered, bool):
            raise _bad("SafetyTriggered must be a Boolean")
        text = information if isinstance(information, str) else ""
        await self.publisher.safety(triggered, text[:1000])
        if triggered and self.station.sm.allowed("halt"):
            await self.station.halt(f"{who} (safety: {text[:200] or 'triggered'})")
        return _ok()

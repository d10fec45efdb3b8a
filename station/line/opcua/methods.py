"""The OPC UA methods' handlers: checked arguments in, one :class:`~station.runtime.Station`
call, OPC UA outputs or a status code out.

Every handler is wrapped by :meth:`Methods.guarded`, which is what asyncua calls: it checks
the session's station role (:func:`station.line.opcua.security.current_user`) and the argument
count, unwraps the variants, and turns a refusal — the station's own
:class:`~drivers.errors.StationError` — into its status code, with the message in
``Diagnostics.LastMethodError``. The handlers hold no station logic: they are the calls
the REST routes make (``submit``, ``start_continuous``, ``prepare`` …), with the same roles
(GetRecipeList and GetResultById: operator; job, state and recipe methods: line).
"""

from __future__ import annotations

import json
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
from station.line.opcua.security import current_user

__all__ = ["Methods"]

_MAX_ID = 64
_MAX_TEXT = 200

#: A refusal's status code, by the station's exception class (first match).
_STATUS = ((StateError, ua.StatusCodes.BadInvalidState),
           (NotFoundError, ua.StatusCodes.BadNotFound),
           (QueueFullError, ua.StatusCodes.BadTooManyOperations),
           (InvalidRequestError, ua.StatusCodes.BadInvalidArgument),
           (ConflictError, ua.StatusCodes.BadInvalidState))


def _status_for(exc: Exception) -> int:
    for cls, code in _STATUS:
        if isinstance(exc, cls):
            return code
    return ua.StatusCodes.BadInternalError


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


def _station_action(name: str) -> Callable[[Methods, str], Awaitable[list[ua.Variant]]]:
    """A handler that calls ``Station.<name>(who)`` and has no outputs."""

    async def handler(self: Methods, who: str) -> list[ua.Variant]:
        await getattr(self.station, name)(who)
        return []

    handler.__name__ = handler.__qualname__ = name
    return handler


class Methods:
    """The handlers of the VisionSystem's methods (the address space binds them)."""

    def __init__(self, station: Any, line: Any, publisher: Any) -> None:
        self.station = station
        self.line = line
        #: :class:`station.line.opcua.publish.Publisher`: LastMethodError, recipes, sequence.
        self.publisher = publisher

    def guarded(self, name: str, needed: str, fn: Callable[..., Awaitable[list[ua.Variant]]],
                n_in: int) -> Callable[..., Awaitable[Any]]:
        """The asyncua callback of method ``name``: role ``needed``, ``n_in`` arguments."""

        async def call(parent_id, *args):
            user = current_user()
            role = getattr(user, "station_role", None)
            if role is None or not role_at_least(role, needed):
                await self.publisher.error(f"{name}: role {role!r} may not call it; it needs "
                                           f"{needed!r}")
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
                await self.publisher.error(f"{name}: {exc}")
                return ua.StatusCode(_status_for(exc))

        return call

    def _recipe_or_selected(self, value: Any) -> str:
        rid = _text(value, "RecipeId", max_len=_MAX_ID, required=False)
        rid = rid or (self.line.selected_recipe or "")
        if not rid:
            raise InvalidRequestError("no RecipeId given and no recipe selected",
                                      device="opcua", hint="call SelectRecipe or pass one")
        return rid

    # ------------------------------------------------------------------ VisionStateMachine
    async def start_single_job(self, who, recipe_id, part_id, meas_id):
        rid = self._recipe_or_selected(recipe_id)
        part = _text(part_id, "PartId", max_len=_MAX_TEXT, required=False)
        meas = _text(meas_id, "MeasId", max_len=_MAX_TEXT, required=False)
        body: dict[str, Any] = {"part_id": part or f"opcua-{self.publisher.sequence + 1}",
                                "recipe_id": rid}
        if meas:
            body["meas_id"] = meas
        job_id, _ = await self.station.submit(body, idempotency_key=None, who=who)
        return [ua.Variant(job_id, ua.VariantType.String)]

    async def start_continuous(self, who, recipe_id, prefix):
        rid = self._recipe_or_selected(recipe_id)
        pre = _text(prefix, "PartPrefix", max_len=64, required=False) or "cont"
        await self.station.start_continuous(rid, pre, who)
        return []

    stop = _station_action("stop_continuous")
    halt = _station_action("halt")
    reset = _station_action("reset")

    async def abort(self, who):
        n = await self.station.abort(who)
        return [ua.Variant(n, ua.VariantType.UInt32)]

    # ------------------------------------------------------------------ RecipeManagement
    async def get_recipe_list(self, who):
        book = self.station.book
        ids = sorted(book.recipes)
        return [ua.Variant(ids, ua.VariantType.String),
                ua.Variant([book.is_prepared(r) for r in ids], ua.VariantType.Boolean)]

    async def prepare(self, who, recipe_id):
        rid = _text(recipe_id, "RecipeId", max_len=_MAX_ID, required=True)
        await self.station.prepare(rid, who)
        await self.publisher.refresh_recipes()
        return [ua.Variant(False, ua.VariantType.Boolean)]

    async def unprepare(self, who, recipe_id):
        rid = _text(recipe_id, "RecipeId", max_len=_MAX_ID, required=True)
        await self.station.unprepare(rid, who)
        return []

    async def select(self, who, recipe_id):
        rid = _text(recipe_id, "RecipeId", max_len=_MAX_ID, required=True)
        await self.line.select(rid)
        return []

    # ------------------------------------------------------------------ ResultManagement
    async def get_result(self, who, result_id):
        jid = _text(result_id, "ResultId", max_len=_MAX_ID, required=True)
        r = await self.station.result(jid)
        content = r.get("content") or {}
        return [ua.Variant(str(r.get("result_state") or ""), ua.VariantType.String),
                ua.Variant(str(content.get("verdict") or ""), ua.VariantType.String),
                ua.Variant(len(content.get("defects") or []), ua.VariantType.UInt32),
                ua.Variant(json.dumps(r, default=str)[:1_000_000], ua.VariantType.String)]

"""Recipes and teaching: list, read and edit recipes; prepare (teach) and unprepare them.

:class:`TeachService` is what the recipe routes, OPC UA and the PLC handshake call. A
prepare runs in the background with the devices to itself (:meth:`Rig.exclusive`),
reports ``RecipePrepareProgress`` events and ends with ``RecipePrepared`` or
``RecipePrepareFailed``; a device error on the way is a device fault like one during a
job.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from typing import Any

from pydantic import ValidationError

from drivers.errors import DeviceError
from pipeline import cancel
from station.errors import ConflictError, InvalidRequestError
from station.inspection import error_rate
from station.inspection.recipes import Recipe, RecipeBook
from station.runtime.inspection import teach_recipe
from station.runtime.jobs import JobService
from station.runtime.notify import Notifier
from station.runtime.rig import Rig
from station.state import State, StateMachine
from station.store import Store

__all__ = ["TeachService"]

log = logging.getLogger("station")

#: Keys of a recipe answer that a client may send back but that are not the recipe's.
_DERIVED_KEYS = ("version", "is_prepared", "prepare", "needs_teach", "parts", "devices",
                 "expected_false_reject_rate", "min_teach_parts", "false_reject")


class TeachService:
    """The recipe book and the teaching of one station."""

    def __init__(self, sm: StateMachine, store: Store, book: RecipeBook, rig: Rig,
                 jobs: JobService, notifier: Notifier) -> None:
        self.sm, self.store, self.book, self.rig = sm, store, book, rig
        self.jobs, self.notifier = jobs, notifier
        self._task: asyncio.Task | None = None
        self._token = threading.Event()  # the running prepare's renders

    # ------------------------------------------------------------------ recipes
    def summaries(self) -> list[dict[str, Any]]:
        """Every recipe with ``id``, ``method``, ``version``, ``is_prepared``."""
        return [self.book.summary(r) for r in sorted(self.book.recipes)]

    def summary(self, rid: str) -> dict[str, Any]:
        return self.book.summary(rid)

    def recipe(self, rid: str) -> dict[str, Any]:
        """The whole recipe with its summary (404 for an unknown id)."""
        return {**self.book.get(rid).public(), **self.book.summary(rid)}

    async def versions(self, rid: str) -> list[dict[str, Any]]:
        self.book.get(rid)
        return await asyncio.to_thread(self.store.recipe_versions, rid)

    async def put(self, rid: str, body: dict[str, Any], who: str) -> dict[str, Any]:
        """Create or change a recipe: a new version, audited; it must be prepared again.
        An invalid body is a 422 naming the key path."""
        self.sm.require("edit_recipe")
        if body.get("id", rid) != rid:
            raise InvalidRequestError(f"body id {body.get('id')!r} differs from the path "
                                      f"{rid!r}", device="recipes")
        body = {k: v for k, v in body.items() if k not in _DERIVED_KEYS}
        try:
            recipe = await asyncio.to_thread(self.book.put, {**body, "id": rid}, who)
        except ValidationError as exc:
            msgs = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}"
                             for e in exc.errors())
            raise InvalidRequestError(f"invalid recipe: {msgs}", device="recipes",
                                      hint=_acquisition_hint(exc, body.get("method"))) from None
        return {**recipe.public(), **self.book.summary(rid)}

    # ------------------------------------------------------------------ teaching
    async def prepare(self, rid: str, who: str) -> asyncio.Task:
        """Start teaching ``rid``; returns the task (progress in ``book.progress``)."""
        self.sm.require("prepare")
        recipe = self.book.get(rid)
        if self._task is not None and not self._task.done():
            raise ConflictError("another recipe is being prepared", device="recipes",
                                hint="wait for RecipePrepared, then try again")
        if self.jobs.in_flight:
            raise ConflictError(f"{len(self.jobs.in_flight)} jobs in flight", device="recipes",
                                hint="prepare when the job queue is empty")
        self.rig.check_budget(recipe, "teaching")
        self.book.progress[rid] = {"state": "preparing", "done": 0, "total": 0, "text": ""}
        self._task = asyncio.create_task(self._prepare(recipe, who),
                                         name=f"station:prepare:{rid}")
        return self._task

    async def continue_teach(self, rid: str | None = None) -> None:
        """Hardware mode: the operator placed the part the fixture asked for."""
        if rid is not None:
            self.book.get(rid)
        self.rig.fixture.confirm_part()

    async def _prepare(self, recipe: Recipe, who: str) -> None:
        rid = recipe.id
        ctx = self.rig.context()

        async def progress(done: int, total: int, text: str) -> None:
            self.book.progress[rid] = {"state": "preparing", "done": done, "total": total,
                                       "text": text}
            self.notifier.publish("RecipePrepareProgress", recipe_id=rid, done=done,
                                  total=total, text=text)

        self._token = token = threading.Event()
        try:
            async with self.rig.exclusive():
                with cancel.bound(token):
                    taught = await teach_recipe(ctx, recipe, progress)
                await asyncio.to_thread(self.book.save_taught, recipe, taught)
        except asyncio.CancelledError:
            self.book.progress[rid] = {"state": "idle"}
            raise
        except Exception as exc:
            self.book.progress[rid] = {"state": "failed", "error": str(exc)}
            self.notifier.publish("RecipePrepareFailed", recipe_id=rid, error=str(exc))
            if isinstance(exc, DeviceError):
                self.rig.fault(exc)
            log.warning("prepare %s failed: %s", rid, exc)
            return
        self.book.progress[rid] = {"state": "prepared", "prepared_at": time.time(),
                                   **error_rate.summary(taught)}
        # Ready as soon as the recipe reads prepared (a client polling is_prepared may
        # submit at once); the audit record follows.
        if self.sm.state is State.INITIALIZED:
            self.sm.to(State.READY, f"recipe {rid} prepared")
        self.notifier.publish("RecipePrepared", recipe_id=rid, version=recipe.version)
        await asyncio.to_thread(self.store.audit, who, "recipe.prepare", rid, None,
                                {"version": recipe.version, "taught": sorted(taught)})

    async def unprepare(self, rid: str, who: str) -> None:
        """Forget what ``rid`` was taught (OPC 40100 UnprepareRecipe); Ready falls back to
        Initialized when no recipe stays prepared."""
        self.sm.require("edit_recipe")
        if (self._task is not None and not self._task.done()) or self.jobs.in_flight:
            raise ConflictError("a recipe is being prepared or jobs are in flight",
                                device="recipes", hint="unprepare when the station is idle")
        was = await asyncio.to_thread(self.book.unprepare, rid)
        await asyncio.to_thread(self.store.audit, who, "recipe.unprepare", rid, was, False)
        self.notifier.publish("RecipeUnprepared", recipe_id=rid)
        if self.sm.state is State.READY and not self.book.any_prepared():
            self.sm.to(State.INITIALIZED, f"recipe {rid} unprepared")

    def cancel(self) -> None:
        """The running prepare's renders end at their next check (a halt, a stop)."""
        self._token.set()

    def tasks(self) -> list[asyncio.Task]:
        """The background task to end when the station stops."""
        return [self._task] if self._task is not None else []


def _acquisition_hint(exc: ValidationError, method: Any) -> str | None:
    """The method's known acquisition keys, when an unknown one was the problem."""
    unknown = [e for e in exc.errors() if e["type"] == "extra_forbidden"
               and tuple(e["loc"][:1]) == ("acquisition",)]
    if not unknown or not isinstance(method, str):
        return None
    from station.inspection.methods import method_params

    try:
        known = sorted(method_params(method).model_fields)
    except KeyError:
        return None
    return f"known acquisition keys of {method!r}: {', '.join(known) or 'none'}"

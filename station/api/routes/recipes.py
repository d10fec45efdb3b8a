"""Recipes: list, read, create/update (versioned, audited), prepare (teach)."""

from __future__ import annotations

import asyncio
from typing import Any

from fastapi import APIRouter, Body, Query
from fastapi.responses import JSONResponse
from pydantic import ValidationError

from station.api.deps import Admin, Line, Operator, StationDep
from station.errors import InvalidRequestError

router = APIRouter(prefix="/api/v1/recipes", tags=["recipes"])


@router.get("", operation_id="list_recipes")
async def list_recipes(station: StationDep, caller: Operator) -> dict:
    """Every recipe with ``id``, ``method``, ``version``, ``is_prepared``."""
    return {"items": [station.book.summary(r) for r in sorted(station.book.recipes)]}


@router.get("/{recipe_id}", operation_id="get_recipe")
async def get_recipe(recipe_id: str, station: StationDep, caller: Operator) -> dict:
    recipe = station.book.get(recipe_id)
    return {**recipe.public(), **station.book.summary(recipe_id)}


@router.get("/{recipe_id}/versions", operation_id="list_recipe_versions")
async def list_versions(recipe_id: str, station: StationDep, caller: Operator) -> dict:
    station.book.get(recipe_id)
    return {"items": await asyncio.to_thread(station.store.recipe_versions, recipe_id)}


@router.put("/{recipe_id}", operation_id="put_recipe")
async def put_recipe(recipe_id: str, station: StationDep, caller: Admin,
                     body: dict[str, Any] = Body(...)) -> dict:
    """Create or change a recipe: a new version, audited; it must be prepared again."""
    station.sm.require("edit_recipe")
    if body.get("id", recipe_id) != recipe_id:
        raise InvalidRequestError(f"body id {body.get('id')!r} differs from the path "
                                  f"{recipe_id!r}", device="recipes")
    body = {k: v for k, v in body.items() if k not in ("version", "is_prepared", "prepare",
                                                     "needs_teach")}
    try:
        recipe = await asyncio.to_thread(station.book.put, {**body, "id": recipe_id},
                                         caller.who)
    except ValidationError as exc:
        msgs = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())
        raise InvalidRequestError(f"invalid recipe: {msgs}", device="recipes",
                                  hint=_acquisition_hint(exc, body.get("method"))) from None
    return {**recipe.public(), **station.book.summary(recipe_id)}


def _acquisition_hint(exc: ValidationError, method: Any) -> str | None:
    """The method's known acquisition keys, when an unknown one was the problem."""
    unknown = [e for e in exc.errors() if e["type"] == "extra_forbidden"
               and tuple(e["loc"][:1]) == ("acquisition",)]
    if not unknown or not isinstance(method, str):
        return None
    from station.methods import method_params

    try:
        known = sorted(method_params(method).model_fields)
    except KeyError:
        return None
    return f"known acquisition keys of {method!r}: {', '.join(known) or 'none'}"


@router.post("/{recipe_id}/prepare", operation_id="prepare_recipe",
             responses={202: {"description": "teaching started"}})
async def prepare(recipe_id: str, station: StationDep, caller: Line,
                  wait: bool = Query(False, description="answer only when teaching ended"),
                  timeout_s: float = Query(600, gt=0, le=3600)) -> JSONResponse:
    """Teach the recipe (reference part, good-part statistics) where its method needs it.

    Progress: ``prepare`` in ``GET /api/v1/recipes/{id}`` and ``RecipePrepareProgress``
    events. With ``wait=true`` the answer comes when teaching has finished.
    """
    task = await station.prepare(recipe_id, caller.who)
    if wait:
        await asyncio.wait_for(asyncio.shield(task), timeout_s)
        summary = station.book.summary(recipe_id)
        return JSONResponse(summary, status_code=200 if summary["is_prepared"] else 409)
    return JSONResponse(station.book.summary(recipe_id), status_code=202)


@router.delete("/{recipe_id}/prepare", operation_id="unprepare_recipe")
async def unprepare(recipe_id: str, station: StationDep, caller: Line) -> dict:
    """Forget what the recipe was taught (OPC 40100 UnprepareRecipe; also over OPC UA)."""
    await station.unprepare(recipe_id, caller.who)
    return station.book.summary(recipe_id)


@router.post("/{recipe_id}/prepare/continue", operation_id="continue_prepare")
async def continue_prepare(recipe_id: str, station: StationDep, caller: Line) -> dict:
    """Hardware mode: the operator placed the part that ``TeachPartRequested`` asked for."""
    station.book.get(recipe_id)
    await station.continue_teach()
    return station.book.summary(recipe_id)

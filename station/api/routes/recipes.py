"""Recipes: list, read, create/update (versioned, audited), prepare (teach)."""

from __future__ import annotations

import asyncio
from typing import Any

from fastapi import APIRouter, Body, Query
from fastapi.responses import JSONResponse

from station.api import models
from station.api.deps import Admin, Line, Operator, TeachDep

router = APIRouter(prefix="/api/v1/recipes", tags=["recipes"])


@router.get("", operation_id="list_recipes", response_model=models.RecipeList)
async def list_recipes(teach: TeachDep, caller: Operator) -> dict:
    """Every recipe with ``id``, ``method``, ``version``, ``is_prepared``."""
    return {"items": teach.summaries()}


@router.get("/{recipe_id}", operation_id="get_recipe", response_model=models.Recipe)
async def get_recipe(recipe_id: str, teach: TeachDep, caller: Operator) -> dict:
    return teach.recipe(recipe_id)


@router.get("/{recipe_id}/versions", operation_id="list_recipe_versions",
            response_model=models.Items)
async def list_versions(recipe_id: str, teach: TeachDep, caller: Operator) -> dict:
    return {"items": await teach.versions(recipe_id)}


@router.put("/{recipe_id}", operation_id="put_recipe", response_model=models.Recipe)
async def put_recipe(recipe_id: str, teach: TeachDep, caller: Admin,
                     body: dict[str, Any] = Body(...)) -> dict:
    """Create or change a recipe: a new version, audited; it must be prepared again."""
    return await teach.put(recipe_id, body, caller.who)


@router.post("/{recipe_id}/prepare", operation_id="prepare_recipe",
             response_model=models.RecipeSummary,
             responses={202: {"description": "teaching started", "model": models.RecipeSummary}})
async def prepare(recipe_id: str, teach: TeachDep, caller: Line,
                  wait: bool = Query(False, description="answer only when teaching ended"),
                  timeout_s: float = Query(600, gt=0, le=3600)) -> JSONResponse:
    """Teach the recipe (reference part, good-part statistics) where its method needs it.

    Progress: ``prepare`` in ``GET /api/v1/recipes/{id}`` and ``RecipePrepareProgress``
    events. With ``wait=true`` the answer comes when teaching has finished.
    """
    task = await teach.prepare(recipe_id, caller.who)
    if wait:
        await asyncio.wait_for(asyncio.shield(task), timeout_s)
        summary = teach.summary(recipe_id)
        return JSONResponse(summary, status_code=200 if summary["is_prepared"] else 409)
    return JSONResponse(teach.summary(recipe_id), status_code=202)


@router.delete("/{recipe_id}/prepare", operation_id="unprepare_recipe",
               response_model=models.RecipeSummary)
async def unprepare(recipe_id: str, teach: TeachDep, caller: Line) -> dict:
    """Forget what the recipe was taught (OPC 40100 UnprepareRecipe; also over OPC UA)."""
    await teach.unprepare(recipe_id, caller.who)
    return teach.summary(recipe_id)


@router.post("/{recipe_id}/prepare/continue", operation_id="continue_prepare",
             response_model=models.RecipeSummary)
async def continue_prepare(recipe_id: str, teach: TeachDep, caller: Line) -> dict:
    """Hardware mode: the operator placed the part that ``TeachPartRequested`` asked for."""
    await teach.continue_teach(recipe_id)
    return teach.summary(recipe_id)

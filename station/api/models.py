"""Typed success bodies of the REST API, for the OpenAPI document.

The routes build their answers as plain dicts (the shapes ARCHITECTURE.md fixes);
these models *describe* those shapes for clients and for the schema-driven campaign
(``tests/station/test_fuzz_api.py`` checks every answer against them). They only
document — nothing is filtered through them — and they allow further keys, so a
field added later does not break a client that validates. :data:`RESPONSES` maps an
``operationId`` to its model; :mod:`station.api.openapi` puts them into the document.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["REQUESTS", "RESPONSES"]

ResultState = Literal["Processing", "Completed", "Aborted", "Failed"]


class _Doc(BaseModel):
    model_config = ConfigDict(extra="allow")


class Health(_Doc):
    status: Literal["ok"]


class Ready(_Doc):
    ready: bool
    reason: str
    state: str
    warming: bool | None = Field(None, description="true while the start-up warms up")


class Condition(_Doc):
    code: str
    text: str
    device: str | None
    since: float


class System(_Doc):
    """OPC 40100 state, conditions, allowed actions, devices, queue, simulator."""

    state: str
    operational: bool
    since: float
    conditions: list[Condition]
    allowed_actions: list[str]
    mode: Literal["simulator", "hardware"]
    ready: bool
    devices: list[str]
    queue: dict[str, int]
    in_flight: dict[str, str]
    uptime_s: float
    simulator: dict[str, Any] | None


class JobAccepted(_Doc):
    job_id: str
    part_id: str
    replayed: bool


class Result(_Doc):
    job_id: str
    seq: int
    part_id: str
    meas_id: str | None
    recipe_id: str
    recipe_version: int
    result_state: ResultState
    created_at: float
    finished_at: float | None
    acknowledged_at: float | None
    acknowledged_by: str | None
    content: dict[str, Any] | None = Field(
        description="verdict, reason, defects, timings_s, pose, artifacts, ... (null while "
        "Processing)")
    stage: str | None = Field(None, description="while in flight: queued, acquiring, ...")


class ResultPage(_Doc):
    items: list[Result]
    next: int | None = Field(description="pass as ?before= for the next page; null at the end")


class PrepareState(_Doc):
    state: str


class RecipeSummary(_Doc):
    id: str
    method: str
    version: int
    description: str
    is_prepared: bool
    needs_teach: bool
    prepare: PrepareState


class RecipeList(_Doc):
    items: list[RecipeSummary]


class Recipe(RecipeSummary):
    """The whole recipe (its keys, ``config/recipes/README``) plus its summary."""


class Items(_Doc):
    items: list[dict[str, Any]]


class SimPart(_Doc):
    name: str | None
    hash: str | None
    defects: list[dict[str, Any]]
    setup: dict[str, Any]
    devices: list[str]


class TokenIssued(_Doc):
    token: str
    role: Literal["operator", "line", "admin"]
    label: str | None


#: operationId → model of its success body (2xx).
RESPONSES: dict[str, type[BaseModel]] = {
    "health": Health,
    "get_system": System,
    "halt": System,
    "reset": System,
    "start_continuous": System,
    "stop_continuous": System,
    "list_conditions": Items,
    "list_audit": Items,
    "create_token": TokenIssued,
    "list_recipes": RecipeList,
    "get_recipe": Recipe,
    "put_recipe": Recipe,
    "list_recipe_versions": Items,
    "prepare_recipe": RecipeSummary,
    "continue_prepare": RecipeSummary,
    "create_job": JobAccepted,
    "list_results": ResultPage,
    "get_result": Result,
    "acknowledge_result": Result,
    "recent_events": Items,
    "get_part": SimPart,
    "place_part": SimPart,
}

#: operationId → (status, model) of answers that are not 2xx but have a body of their own.
OTHER: dict[str, tuple[str, type[BaseModel]]] = {
    "ready": ("503", Ready),
}

#: operationId → model of the request body where the route takes a free mapping.
REQUESTS: dict[str, str] = {
    "put_recipe": "station.recipes:Recipe",
}

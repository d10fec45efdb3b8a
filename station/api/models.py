"""Typed success bodies of the REST API: the ``response_model`` of every JSON route.

The services build their answers as plain dicts (the shapes ARCHITECTURE.md fixes);
these models *describe* those shapes for clients and for the schema-driven campaign
(``tests/station/test_fuzz_api.py`` checks every answer against them). An answer is
validated against its route's model (a wrong shape is a server error, not a silent
change) and then sent exactly as the service built it: :class:`_Doc` adds no defaults,
reorders no keys and converts no numbers, and the models allow further keys, so a field
added later does not break a client that validates. :data:`OTHER` and :data:`REQUESTS`
are what :mod:`station.api.openapi` adds to the document besides.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    model_serializer,
    model_validator,
)

__all__ = ["OTHER", "REQUESTS"]

ResultState = Literal["Processing", "Completed", "Aborted", "Failed"]


class _Doc(BaseModel):
    """Validates an answer, then serialises it as it was given (see the module docstring)."""

    model_config = ConfigDict(extra="allow")
    _given: Any = PrivateAttr(None)

    @model_validator(mode="wrap")
    @classmethod
    def _keep(cls, data: Any, handler: Any) -> Any:
        model = handler(data)
        if isinstance(data, dict):
            model._given = data
        return model

    @model_serializer(mode="wrap")
    def _as_given(self, handler: Any):  # no return type: the schema stays the model's
        return self._given if self._given is not None else handler(self)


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
    created_at_iso: str | None = Field(None, description="created_at as ISO 8601 UTC")
    finished_at_iso: str | None = Field(None, description="finished_at as ISO 8601 UTC")
    acknowledged_at_iso: str | None = Field(None, description="acknowledged_at, ISO 8601 UTC")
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
    parts: list[str] = Field(description="scenes the teach step uses (simulator), without #k")
    devices: list[str] = Field(description="device kinds the recipe's method drives")
    expected_false_reject_rate: float | None = Field(
        None, description="per part, from the taught lot (station.inspection.error_rate); "
        "null while unprepared or for a threshold that is not taught")
    min_teach_parts: int | None = Field(
        None, description="good parts the recipe needs for its stated rate (or, for a k "
        "recipe, for 1 false reject in 1000); null: no lot up to 1000 meets it")
    false_reject: dict[str, Any] | None = Field(
        None, description="the teach report: n_parts, samples_judged, multiplier, "
        "expected_false_rejects_per_1000, target_rate")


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


class CalibrationStatus(_Doc):
    progress: dict[str, Any] = Field(description="state: idle, running, done or failed")
    calibration: dict[str, Any] | None = Field(description="summary of the stored record")


class CalibrationRecord(_Doc):
    """Central pixels per lens, usable mask, camera-to-display map, rotation, phase."""

    calibrated_at: float


class PixelForRay(_Doc):
    pixel: list[int] = Field(description="[v, u] on the display")
    ok: bool


class WhoAmI(_Doc):
    role: str
    who: str
    mode: str
    stop_role: str = Field(description="the least role that may Stop and Halt "
                           "(auth.operator_can_stop)")


class DashboardStats(_Doc):
    parts: int
    ok: int
    nok: int
    errors: int
    failed: int
    aborted: int
    processing: int
    yield_: float | None = Field(alias="yield", description="OK / (OK + NOK)")
    cycle_s: dict[str, Any]
    trend: list[dict[str, Any]]
    at: float


class DeviceStatus(_Doc):
    kind: str
    label: str
    status: Literal["fault", "connected", "disconnected", "absent"]
    driver: str | None
    info: dict[str, Any] | None
    conditions: list[dict[str, Any]]


class DeviceStatusList(_Doc):
    items: list[DeviceStatus]
    mode: str
    station_conditions: list[dict[str, Any]]


class SceneList(_Doc):
    items: list[dict[str, Any]]
    mode: str


class Chart(_Doc):
    name: str
    title: str
    bytes: int
    modified: float
    url: str


class ChartList(_Doc):
    items: list[Chart]


class ReplayStarted(_Doc):
    replay_id: str
    state: Literal["running", "queued"]
    parts: int


class Replay(_Doc):
    replay_id: str
    state: str = Field(description="running, completed or failed")
    progress: dict[str, Any]


class ReplayList(_Doc):
    items: list[Replay]


class ReplayResult(_Doc):
    replay_id: str
    job_id: str
    stored: str = Field(description="the stored result's path")


#: operationId → (status, model) of answers that are not 2xx but have a body of their own.
OTHER: dict[str, tuple[str, type[BaseModel]]] = {
    "ready": ("503", Ready),
}

#: operationId → model of the request body where the route takes a free mapping.
REQUESTS: dict[str, str] = {
    "put_recipe": "station.inspection.recipes:Recipe",
}

"""The station's events as typed models: one class per event type, the payload from it.

Every event the station publishes (SSE ``data:``, the webhook body's ``data``, the
durable events table) has a pydantic model here named like its type. The bus
validates an event's data against its model when it is published or allocated and
sends the model's JSON form, so a publisher that forgets a field or misspells one
fails at once (in the tests) instead of sending a payload a PLC or MES cannot read.

New event types: add a class and list it in :data:`EVENT_TYPES`. A type without a
model is passed through unchanged (a subsystem may publish its own), but every type
the station itself publishes has one (``tests/station/test_event_types.py``).
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError

__all__ = ["EVENT_TYPES", "EventData", "payload"]


class EventData(BaseModel):
    """Base of every event payload: frozen, unknown fields refused."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class StateChanged(EventData):
    old: str
    new: str
    reason: str


class StationStopping(EventData):
    pass


class ConditionRaised(EventData):
    code: str
    text: str
    device: str


class ConditionCleared(EventData):
    code: str
    text: str
    device: str


class StorageLow(EventData):
    free_mb: float
    warn_mb: float


class AcquisitionDone(EventData):
    job_id: str
    part_id: str
    recipe_id: str
    bytes: int


class ResultReady(EventData):
    job_id: str
    part_id: str | None
    result_state: str
    verdict: str | None
    reason: str | None


class RecipePrepareProgress(EventData):
    recipe_id: str
    done: int
    total: int
    text: str


class RecipePrepared(EventData):
    recipe_id: str
    version: int


class RecipePrepareFailed(EventData):
    recipe_id: str
    error: str


class RecipeUnprepared(EventData):
    recipe_id: str


class TeachPartRequested(EventData):
    what: str


class PartPlaced(EventData):
    scene: str | None


class LfgCalibrationProgress(EventData):
    done: int
    total: int
    text: str


class LfgCalibrationFailed(EventData):
    error: str


class LfgCalibrated(EventData):
    """The stored calibration's summary (every field absent when none was stored)."""

    calibrated_at: float | None = None
    lens_grid: list[int] | None = None
    usable_lenses: int | None = None
    unusable_lenses: int | None = None
    lens_rotation_deg: float | None = None
    lens_pitch_px: float | None = None
    display_shape: list[int] | None = None
    images: Any = None
    seconds: Any = None
    decoded_fraction: Any = None


#: Event type name → payload model.
EVENT_TYPES: dict[str, type[EventData]] = {cls.__name__: cls for cls in (
    StateChanged, StationStopping, ConditionRaised, ConditionCleared, StorageLow,
    AcquisitionDone, ResultReady,
    RecipePrepareProgress, RecipePrepared, RecipePrepareFailed, RecipeUnprepared,
    TeachPartRequested, PartPlaced, LfgCalibrationProgress, LfgCalibrationFailed,
    LfgCalibrated,
)}


def payload(type_: str, data: dict[str, Any]) -> dict[str, Any]:
    """The JSON payload of an event of ``type_`` with ``data``, validated by its model.

    Raises
    ------
    ValueError
        Naming the event type and the field, when ``data`` does not fit the model.
    """
    model = EVENT_TYPES.get(type_)
    if model is None:
        return data
    try:
        return model.model_validate(data).model_dump(mode="json", exclude_unset=True)
    except ValidationError as exc:
        raise ValueError(f"event {type_}: {exc}") from None

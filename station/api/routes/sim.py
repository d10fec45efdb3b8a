"""Simulator control (simulator mode only): place the next part."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, Field, WithJsonSchema, field_validator

from station.api import models
from station.api.deps import Line, Operator, RigDep
from station.api.limits import check_scene_shape
from station.errors import NotFoundError

router = APIRouter(prefix="/api/v1/sim", tags=["simulator"])

#: A scene name as the API takes it: a file stem in ``scenes_dir``, optionally ``#k``.
SCENE_REF = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}(#[0-9]{1,9})?$"


class PartPlacement(BaseModel):
    model_config = ConfigDict(extra="forbid")
    # The name's pattern is documented here and checked by the station (422 saying why).
    scene: (Annotated[str, Field(max_length=120),
                      WithJsonSchema({"type": "string", "pattern": SCENE_REF, "maxLength": 120})]
            | Annotated[dict[str, Any], WithJsonSchema({"$ref": "#/components/schemas/Scene"})]
            ) = Field(description="a scene name in the scenes folder (`name` or `name#k`, never "
                                  "a path) or an inline scene object (config/scenes/README.md)")

    @field_validator("scene", mode="before")
    @classmethod
    def _bounded(cls, v: Any) -> Any:
        # Before pydantic copies the mapping: list lengths and nesting at the documented
        # limits (62 defects, ...), so an oversized body is refused in O(limit).
        if isinstance(v, dict):
            check_scene_shape(v)
        return v


@router.put("/part", operation_id="place_part", response_model=models.SimPart)
async def place_part(body: PartPlacement, rig: RigDep, caller: Line) -> dict:
    """Place the next simulated part: a scene name from ``config/scenes/`` or an inline
    scene (the keys of ``config/scenes/README.md``). Acquisition settings come from the
    recipe of the job. 404 in hardware mode, 422 for an invalid scene."""
    return await rig.place_part_async(body.scene)  # validation off the event loop


@router.get("/part", operation_id="get_part", response_model=models.SimPart)
async def get_part(rig: RigDep, caller: Operator) -> dict:
    """The placed part (scene name, ground-truth defects) and the bench's setup."""
    described = rig.fixture.describe()
    if described is None:
        raise NotFoundError("no simulator in hardware mode", device="sim")
    return described

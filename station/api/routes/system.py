"""The system: state (OPC 40100), halt/reset, continuous mode, conditions, audit, tokens."""

from __future__ import annotations

from collections.abc import Awaitable
from typing import Literal

from fastapi import APIRouter, Query
from pydantic import BaseModel, ConfigDict, Field

from station.api import models
from station.api.deps import AccessDep, Admin, ControlDep, Line, Operator, Stopper
from station.runtime.control import ControlService

router = APIRouter(prefix="/api/v1", tags=["system"])


class ContinuousStart(BaseModel):
    model_config = ConfigDict(extra="forbid")
    recipe_id: str
    part_prefix: str = Field("cont", max_length=64)


class TokenCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    role: Literal["operator", "line", "admin"]
    label: str | None = Field(None, max_length=200)
    expires_in_s: float | None = Field(
        None, gt=0, le=10 * 365 * 86400,
        description="lifetime in seconds (default: auth.token_ttl_days; at most 10 years)")


@router.get("/system", operation_id="get_system", response_model=models.System)
async def get_system(control: ControlDep, caller: Operator) -> dict:
    """State, active conditions, allowed actions, devices, queue."""
    return control.system()


@router.post("/system/halt", operation_id="halt", response_model=models.System)
async def halt(control: ControlDep, caller: Stopper) -> dict:
    """Stop everything and make the devices safe (laser off); pending jobs are aborted.
    Role line, or operator where ``auth.operator_can_stop`` is set."""
    return await _then_system(control, control.halt(caller.who))


@router.post("/system/reset", operation_id="reset", response_model=models.System)
async def reset(control: ControlDep, caller: Line) -> dict:
    """Leave Error or Halted once the faulted devices answer again (409 while they do not)."""
    return await _then_system(control, control.reset(caller.who))


@router.post("/system/continuous", operation_id="start_continuous", response_model=models.System)
async def start_continuous(body: ContinuousStart, control: ControlDep, caller: Line) -> dict:
    """Enter ContinuousExecution: inspect parts back to back with ``recipe_id``."""
    return await _then_system(control, control.start_continuous(body.recipe_id,
                                                                body.part_prefix, caller.who))


@router.delete("/system/continuous", operation_id="stop_continuous", response_model=models.System)
async def stop_continuous(control: ControlDep, caller: Stopper) -> dict:
    """Leave ContinuousExecution after the part in the machine (role line, or operator
    where ``auth.operator_can_stop`` is set)."""
    return await _then_system(control, control.stop_continuous(caller.who))


async def _then_system(control: ControlService, action: Awaitable[None]) -> dict:
    """Run a system action; answer the system as it is afterwards (like ``GET /system``)."""
    await action
    return control.system()


@router.get("/conditions", operation_id="list_conditions", response_model=models.Items)
async def list_conditions(control: ControlDep, caller: Operator,
                          active: bool = False, limit: int = Query(100, ge=1, le=1000)) -> dict:
    return {"items": await control.conditions(active=active, limit=limit)}


@router.get("/audit", operation_id="list_audit", response_model=models.Items)
async def list_audit(control: ControlDep, caller: Admin, target: str | None = None,
                     limit: int = Query(100, ge=1, le=1000)) -> dict:
    """Who changed what, with old and new values (newest first)."""
    return {"items": await control.audit_log(target=target, limit=limit)}


@router.post("/tokens", operation_id="create_token",
             response_model=models.TokenIssued, status_code=201)
async def create_token(body: TokenCreate, access: AccessDep, caller: Admin) -> dict:
    """Issue a bearer token with a role; it is shown only in this answer (the station keeps
    its SHA-256). ``id`` names it for ``GET``/``DELETE /api/v1/tokens``."""
    return await access.create(body.role, body.label, body.expires_in_s, caller.who)

"""The system: state (OPC 40100), halt/reset, continuous mode, conditions, audit, tokens."""

from __future__ import annotations

import asyncio
import time
from typing import Literal

from fastapi import APIRouter, Query
from pydantic import BaseModel, ConfigDict, Field

from station.api.deps import Admin, Line, Operator, StationDep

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


@router.get("/system", operation_id="get_system")
async def get_system(station: StationDep, caller: Operator) -> dict:
    """State, active conditions, allowed actions, devices, queue."""
    return station.system()


@router.post("/system/halt", operation_id="halt")
async def halt(station: StationDep, caller: Line) -> dict:
    """Stop everything and make the devices safe (laser off); pending jobs are aborted."""
    await station.halt(caller.who)
    return station.system()


@router.post("/system/reset", operation_id="reset")
async def reset(station: StationDep, caller: Line) -> dict:
    """Leave Error or Halted once the faulted devices answer again (409 while they do not)."""
    await station.reset(caller.who)
    return station.system()


@router.post("/system/continuous", operation_id="start_continuous")
async def start_continuous(body: ContinuousStart, station: StationDep, caller: Line) -> dict:
    """Enter ContinuousExecution: inspect parts back to back with ``recipe_id``."""
    await station.start_continuous(body.recipe_id, body.part_prefix, caller.who)
    return station.system()


@router.delete("/system/continuous", operation_id="stop_continuous")
async def stop_continuous(station: StationDep, caller: Line) -> dict:
    await station.stop_continuous(caller.who)
    return station.system()


@router.get("/conditions", operation_id="list_conditions")
async def list_conditions(station: StationDep, caller: Operator,
                          active: bool = False, limit: int = Query(100, ge=1, le=1000)) -> dict:
    rows = await asyncio.to_thread(station.store.list_conditions, active_only=active,
                                   limit=limit)
    return {"items": rows}


@router.get("/audit", operation_id="list_audit")
async def list_audit(station: StationDep, caller: Admin, target: str | None = None,
                     limit: int = Query(100, ge=1, le=1000)) -> dict:
    """Who changed what, with old and new values (newest first)."""
    return {"items": await asyncio.to_thread(station.store.list_audit, limit=limit,
                                             target=target)}


@router.post("/tokens", operation_id="create_token", status_code=201)
async def create_token(body: TokenCreate, station: StationDep, caller: Admin) -> dict:
    """Issue a bearer token with a role; it is shown only in this answer (the station keeps
    its SHA-256). ``id`` names it for ``GET``/``DELETE /api/v1/tokens``."""
    auth = station.authenticator
    token = auth.new_token()
    ttl = body.expires_in_s
    if ttl is None and auth.token_ttl_days is not None:
        ttl = auth.token_ttl_days * 86400
    expires_at = None if ttl is None else time.time() + ttl
    rec = await asyncio.to_thread(station.store.add_token, token, body.role, body.label,
                                  caller.who, expires_at=expires_at)
    await asyncio.to_thread(station.store.audit, caller.who, "token.create", rec["id"], None,
                            {"role": body.role, "label": body.label, "expires_at": expires_at})
    return {"token": token, "role": body.role, "label": body.label, "id": rec["id"],
            "expires_at": expires_at}

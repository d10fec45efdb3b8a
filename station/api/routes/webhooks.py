"""The webhook outbox (admin): deliveries per endpoint and state, the dead letters,
putting a dead delivery back in line, and endpoints registered at run time."""

from __future__ import annotations

import asyncio
from typing import Literal

from fastapi import APIRouter, Query
from pydantic import BaseModel, ConfigDict, Field

from station.api.deps import Admin, NotifierDep, Operator

router = APIRouter(prefix="/api/v1/webhooks", tags=["webhooks"])


class EndpointSummary(BaseModel):
    endpoint: str = Field(description="the URL (below admin without credentials or query)")
    events: list[str]
    pending: int
    delivered: int
    dead: int


class Summary(BaseModel):
    items: list[EndpointSummary]


class Delivery(BaseModel):
    id: int
    endpoint: str
    event_id: int
    event_type: str
    job_id: str | None
    state: Literal["pending", "delivered", "dead"]
    attempts: int
    next_attempt_at: float
    last_error: str | None
    created_at: float
    finished_at: float | None


class Deliveries(BaseModel):
    items: list[Delivery]


class Retried(BaseModel):
    id: int
    state: Literal["pending"]


@router.get("", operation_id="webhook_summary", response_model=Summary)
async def summary(notifier: NotifierDep, caller: Operator) -> dict:
    """Each configured endpoint with its count of pending, delivered and dead deliveries
    (never the secret; below admin, the URL without credentials or query)."""
    return {"items": await notifier.summary(caller.role)}


@router.get("/deliveries", operation_id="list_webhook_deliveries", response_model=Deliveries)
async def deliveries(
    notifier: NotifierDep, caller: Admin,
    state: Literal["pending", "delivered", "dead"] | None = Query(
        None, description="dead: the dead-letter list (given up after the last attempt)"),
    endpoint: str | None = Query(None, max_length=2000),
    limit: int = Query(100, ge=1, le=1000),
    before: int | None = Query(None, ge=1, le=2**62, description="page: rows with a lower id"),
) -> dict:
    """Webhook deliveries, newest first: ``id``, ``endpoint``, ``event_id``, ``event_type``,
    ``job_id``, ``state``, ``attempts``, ``next_attempt_at``, ``last_error``, times."""
    return {"items": await notifier.deliveries(state=state, endpoint=endpoint, limit=limit,
                                               before=before)}


@router.post("/deliveries/{delivery_id}/retry", operation_id="retry_webhook_delivery",
             response_model=Retried,
             responses={409: {"description": "the delivery is not dead (or does not exist)"}})
async def retry(delivery_id: int, notifier: NotifierDep, caller: Admin) -> dict:
    """Put a dead delivery back in line (a fresh round of attempts, in its original order)."""
    await notifier.retry(delivery_id, caller.who)
    return {"id": delivery_id, "state": "pending"}


# ------------------------------------------------ endpoints registered through the API
class EndpointCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    url: str = Field(max_length=2000, description="http(s) URL of the MES receiver; no "
                     "loopback or link-local host unless webhook_local_targets is set")
    secret: str = Field(min_length=8, max_length=500,
                        description="shared secret: 'whsec_' + base64, or raw text")
    events: list[str] = Field(["ResultReady"], max_length=32)
    max_attempts: int = Field(5, ge=1, le=20)
    backoff_s: float = Field(1.0, gt=0, le=3600)
    timeout_s: float = Field(5.0, gt=0, le=60)


class Endpoint(BaseModel):
    id: str
    url: str
    events: list[str]
    created_at: float
    created_by: str | None


class Endpoints(BaseModel):
    items: list[Endpoint]


@router.get("/endpoints", operation_id="list_webhook_endpoints", response_model=Endpoints)
async def list_endpoints(notifier: NotifierDep, caller: Admin) -> dict:
    """Endpoints registered through the API (those of station.yaml are in ``GET
    /api/v1/webhooks``); never the secret."""
    return {"items": notifier.registry.listing()}


@router.post("/endpoints", operation_id="create_webhook_endpoint", response_model=Endpoint,
             status_code=201,
             responses={409: {"description": "a webhook to this URL exists already"},
                        422: {"description": "invalid, unresolvable or refused URL"}})
async def create_endpoint(body: EndpointCreate, notifier: NotifierDep, caller: Admin) -> dict:
    """Register an endpoint: deliveries start at once and it survives restarts (audited)."""
    shown = await notifier.registry.add(body.model_dump(), caller.who)
    await asyncio.to_thread(notifier.store.audit, caller.who, "webhook.create", shown["id"],
                            None, {"url": shown["url"], "events": shown["events"]})
    return shown


@router.delete("/endpoints/{endpoint_id}", operation_id="delete_webhook_endpoint",
               response_model=Endpoint)
async def delete_endpoint(endpoint_id: str, notifier: NotifierDep, caller: Admin) -> dict:
    """Stop delivering to a registered endpoint (its outbox rows stay listed; audited)."""
    shown = await notifier.registry.remove(endpoint_id)
    await asyncio.to_thread(notifier.store.audit, caller.who, "webhook.delete", endpoint_id,
                            {"url": shown["url"]}, None)
    return shown

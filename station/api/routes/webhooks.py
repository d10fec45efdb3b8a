"""The webhook outbox (admin): deliveries per endpoint and state, the dead letters, and
putting a dead delivery back in line."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Query
from pydantic import BaseModel, Field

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

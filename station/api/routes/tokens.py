"""API tokens (admin): list them and revoke one. ``POST /api/v1/tokens`` (in ``system``)
creates them; the secret itself is shown only then, the station keeps its SHA-256."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Query
from pydantic import BaseModel, Field

from station.api.deps import AccessDep, Admin

router = APIRouter(prefix="/api/v1/tokens", tags=["system"])


class TokenRecord(BaseModel):
    """A token as the station knows it: never the secret, never its hash."""

    id: str = Field(description="tok_<12 hex>: names the token in the audit log and DELETE")
    role: str
    label: str | None
    created_at: float
    created_by: str | None
    expires_at: float | None = Field(description="Unix time; null: no expiry")
    revoked_at: float | None
    revoked_by: str | None = None
    last_used_at: float | None = Field(description="to the minute")


class TokenList(BaseModel):
    items: list[TokenRecord]

TokenId = Annotated[str, Path(min_length=1, max_length=64, pattern=r"^tok_[0-9a-f]+$")]


@router.get("", operation_id="list_tokens", response_model=TokenList)
async def list_tokens(access: AccessDep, caller: Admin,
                      revoked: bool = Query(False, description="include revoked tokens")
                      ) -> dict:
    """Tokens created through the API: id, role, label, created/expiry/revocation times and
    when each was last used (to the minute). Never the token or its hash."""
    return {"items": await access.list(revoked=revoked)}


@router.delete("/{token_id}", operation_id="revoke_token", response_model=TokenRecord,
               responses={404: {"description": "no token with this id"}})
async def revoke_token(token_id: TokenId, access: AccessDep, caller: Admin) -> dict:
    """Revoke a token: it is refused from the next request on (401). Recorded in the audit
    log (``token.revoke``); revoking a revoked token answers the record unchanged."""
    return await access.revoke(token_id, caller.who)

"""API tokens (admin): list them and revoke one. ``POST /api/v1/tokens`` (in ``system``)
creates them; the secret itself is shown only then, the station keeps its SHA-256."""

from __future__ import annotations

import asyncio
from typing import Annotated

from fastapi import APIRouter, Path, Query

from station.api.deps import Admin, StationDep
from station.errors import NotFoundError

router = APIRouter(prefix="/api/v1/tokens", tags=["system"])

TokenId = Annotated[str, Path(min_length=1, max_length=64, pattern=r"^tok_[0-9a-f]+$")]


@router.get("", operation_id="list_tokens")
async def list_tokens(station: StationDep, caller: Admin,
                      revoked: bool = Query(False, description="include revoked tokens")
                      ) -> dict:
    """Tokens created through the API: id, role, label, created/expiry/revocation times and
    when each was last used (to the minute). Never the token or its hash."""
    return {"items": await asyncio.to_thread(station.store.list_tokens,
                                             include_revoked=revoked)}


@router.delete("/{token_id}", operation_id="revoke_token")
async def revoke_token(token_id: TokenId, station: StationDep, caller: Admin) -> dict:
    """Revoke a token: it is refused from the next request on (401). Recorded in the audit
    log (``token.revoke``); revoking a revoked token answers the record unchanged."""
    rec = await asyncio.to_thread(station.store.revoke_token, token_id, caller.who)
    if rec is None:
        raise NotFoundError(f"no token {token_id!r}", device="auth",
                            hint="GET /api/v1/tokens lists them")
    await asyncio.to_thread(station.store.audit, caller.who, "token.revoke", token_id, None,
                            {"revoked_at": rec["revoked_at"], "role": rec["role"],
                             "label": rec["label"]})
    return rec

"""Dependencies for routes: the running station and the caller's role."""

from __future__ import annotations

import asyncio
import hashlib
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request, Security
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from station.runtime import Station

__all__ = ["Admin", "Caller", "Line", "Operator", "StationDep"]


async def get_station(request: Request) -> Station:
    # async: a plain ``def`` dependency costs every request a hop through the thread pool
    return request.app.state.station


StationDep = Annotated[Station, Depends(get_station)]


@dataclass(frozen=True)
class Caller:
    role: str
    who: str  # for the audit log: role and a short, non-reversible token tag


#: Declares the bearer scheme in OpenAPI (``components.securitySchemes.bearer`` and
#: ``security`` on every operation that takes a token). It only documents: the header
#: itself is checked by :meth:`station.auth.Authenticator.require_caller`, which answers
#: in the station's error shape.
_bearer = HTTPBearer(auto_error=False, scheme_name="bearer",
                     description="a station token: `Authorization: Bearer <token>`")


def _require(needed: str):
    async def dep(request: Request, station: StationDep,
                  _credentials: Annotated[HTTPAuthorizationCredentials | None,
                                          Security(_bearer)] = None) -> Caller:
        # On the event loop for the tokens known without the store (admin, static): no
        # thread-pool hop per request, which under load cost polled routes such as
        # ``GET /system`` most of their latency; an API token's store lookup (SQLite)
        # still runs in a thread.
        authorization = request.headers.get("authorization")
        client = request.client.host if request.client else "unknown"
        auth = station.authenticator
        identity = auth.identify_local(authorization, client)
        if identity is None:
            identity = await asyncio.to_thread(auth.identify, authorization, client)
        role, token_id = auth.check_role(identity, needed)
        tag = token_id or hashlib.sha256((authorization or "").encode()).hexdigest()[:8]
        return Caller(role, f"{role}:{tag}")

    return dep


Operator = Annotated[Caller, Depends(_require("operator"))]
Line = Annotated[Caller, Depends(_require("line"))]
Admin = Annotated[Caller, Depends(_require("admin"))]

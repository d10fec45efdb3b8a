"""Dependencies for routes: the running station and the caller's role."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request, Security
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from station.runtime import Station

__all__ = ["Admin", "Caller", "Line", "Operator", "StationDep"]


def get_station(request: Request) -> Station:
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
    def dep(request: Request, station: StationDep,
            _credentials: Annotated[HTTPAuthorizationCredentials | None,
                                    Security(_bearer)] = None) -> Caller:
        authorization = request.headers.get("authorization")
        client = request.client.host if request.client else "unknown"
        role, token_id = station.authenticator.require_caller(authorization, needed, client)
        tag = token_id or hashlib.sha256((authorization or "").encode()).hexdigest()[:8]
        return Caller(role, f"{role}:{tag}")

    return dep


Operator = Annotated[Caller, Depends(_require("operator"))]
Line = Annotated[Caller, Depends(_require("line"))]
Admin = Annotated[Caller, Depends(_require("admin"))]

"""Dependencies for routes: the running station and the caller's role."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Header, Request

from station.runtime import Station

__all__ = ["Admin", "Caller", "Line", "Operator", "StationDep"]


def get_station(request: Request) -> Station:
    return request.app.state.station


StationDep = Annotated[Station, Depends(get_station)]


@dataclass(frozen=True)
class Caller:
    role: str
    who: str  # for the audit log: role and a short, non-reversible token tag


def _require(needed: str):
    def dep(request: Request, station: StationDep,
            authorization: Annotated[str | None, Header()] = None) -> Caller:
        client = request.client.host if request.client else "unknown"
        role, token_id = station.authenticator.require_caller(authorization, needed, client)
        tag = token_id or hashlib.sha256((authorization or "").encode()).hexdigest()[:8]
        return Caller(role, f"{role}:{tag}")

    return dep


Operator = Annotated[Caller, Depends(_require("operator"))]
Line = Annotated[Caller, Depends(_require("line"))]
Admin = Annotated[Caller, Depends(_require("admin"))]

"""Dependencies for routes: the station's services and the caller's role.

A route names the service it needs (``jobs: JobsDep``, ``teach: TeachDep``, ...); each
comes from the :class:`~station.runtime.Station` the app's lifespan created
(``request.app.state.station``). Routes never reach into the station's internals.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any, TypeVar

from fastapi import Depends, Request, Security
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from station.runtime import Station
from station.runtime.access import AccessService
from station.runtime.calibration import CalibrationService
from station.runtime.control import ControlService
from station.runtime.jobs import JobService
from station.runtime.metrics import Metrics
from station.runtime.notify import Notifier
from station.runtime.replays import ReplayService
from station.runtime.results import ResultService
from station.runtime.rig import Rig
from station.runtime.teach import TeachService
from station.settings import Settings

__all__ = ["AccessDep", "Admin", "CalibrationDep", "Caller", "ControlDep", "JobsDep", "Line",
           "MetricsDep", "NotifierDep", "Operator", "ReplaysDep", "ResultsDep", "RigDep",
           "SettingsDep", "StationDep", "TeachDep"]


async def get_station(request: Request) -> Station:
    # async (like the services below): a plain ``def`` costs each request a hop through
    # the thread pool
    return request.app.state.station


StationDep = Annotated[Station, Depends(get_station)]
T = TypeVar("T")


def _service(pick: Callable[[Station], T]) -> Any:
    """``Depends`` on the service ``pick`` takes from the app's station."""

    async def service(station: StationDep) -> T:
        return pick(station)

    return Depends(service)


SettingsDep = Annotated[Settings, _service(lambda s: s.settings)]
AccessDep = Annotated[AccessService, _service(lambda s: s.access)]
CalibrationDep = Annotated[CalibrationService, _service(lambda s: s.calibration)]
ControlDep = Annotated[ControlService, _service(lambda s: s.control)]
JobsDep = Annotated[JobService, _service(lambda s: s.jobs)]
MetricsDep = Annotated[Metrics, _service(lambda s: s.metrics)]
NotifierDep = Annotated[Notifier, _service(lambda s: s.notifier)]
ReplaysDep = Annotated[ReplayService, _service(lambda s: s.replays)]
ResultsDep = Annotated[ResultService, _service(lambda s: s.results)]
RigDep = Annotated[Rig, _service(lambda s: s.rig)]
TeachDep = Annotated[TeachService, _service(lambda s: s.teach)]


@dataclass(frozen=True)
class Caller:
    role: str
    who: str  # for the audit log: role and a short, non-reversible token tag
    token_id: str | None = None  # an API token's id (None: the admin or a static token)


#: Declares the bearer scheme in OpenAPI (``components.securitySchemes.bearer`` and
#: ``security`` on every operation that takes a token). It only documents: the header
#: itself is checked by :meth:`station.auth.Authenticator.require_caller`, which answers
#: in the station's error shape.
_bearer = HTTPBearer(auto_error=False, scheme_name="bearer",
                     description="a station token: `Authorization: Bearer <token>`")


def _require(needed: str):
    async def dep(request: Request, access: AccessDep,
                  _credentials: Annotated[HTTPAuthorizationCredentials | None,
                                          Security(_bearer)] = None) -> Caller:
        # On the event loop for the tokens known without the store (admin, static): no
        # thread-pool hop per request, which under load cost polled routes such as
        # ``GET /system`` most of their latency; an API token's store lookup (SQLite)
        # still runs in a thread (AccessService.caller).
        authorization = request.headers.get("authorization")
        client = request.client.host if request.client else "unknown"
        role, token_id = await access.caller(authorization, needed, client)
        tag = token_id or hashlib.sha256((authorization or "").encode()).hexdigest()[:8]
        return Caller(role, f"{role}:{tag}", token_id)

    return dep


Operator = Annotated[Caller, Depends(_require("operator"))]
Line = Annotated[Caller, Depends(_require("line"))]
Admin = Annotated[Caller, Depends(_require("admin"))]

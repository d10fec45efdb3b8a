"""Dependencies for routes: the station's services and the caller's role.

A route names the service it needs (``jobs: JobsDep``, ``teach: TeachDep``, ...); each
comes from the :class:`~station.runtime.Station` the app's lifespan created
(``request.app.state.station``). Routes never reach into the station's internals.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Annotated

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


def get_station(request: Request) -> Station:
    return request.app.state.station


StationDep = Annotated[Station, Depends(get_station)]

#: Each service of the app's station, for ``Annotated[..., Depends(...)]`` parameters.
_station = Depends(get_station)
SettingsDep = Annotated[Settings, Depends(lambda s=_station: s.settings)]
AccessDep = Annotated[AccessService, Depends(lambda s=_station: s.access)]
CalibrationDep = Annotated[CalibrationService, Depends(lambda s=_station: s.calibration)]
ControlDep = Annotated[ControlService, Depends(lambda s=_station: s.control)]
JobsDep = Annotated[JobService, Depends(lambda s=_station: s.jobs)]
MetricsDep = Annotated[Metrics, Depends(lambda s=_station: s.metrics)]
NotifierDep = Annotated[Notifier, Depends(lambda s=_station: s.notifier)]
ReplaysDep = Annotated[ReplayService, Depends(lambda s=_station: s.replays)]
ResultsDep = Annotated[ResultService, Depends(lambda s=_station: s.results)]
RigDep = Annotated[Rig, Depends(lambda s=_station: s.rig)]
TeachDep = Annotated[TeachService, Depends(lambda s=_station: s.teach)]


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
    def dep(request: Request, access: AccessDep,
            _credentials: Annotated[HTTPAuthorizationCredentials | None,
                                    Security(_bearer)] = None) -> Caller:
        authorization = request.headers.get("authorization")
        client = request.client.host if request.client else "unknown"
        role, token_id = access.caller(authorization, needed, client)
        tag = token_id or hashlib.sha256((authorization or "").encode()).hexdigest()[:8]
        return Caller(role, f"{role}:{tag}")

    return dep


Operator = Annotated[Caller, Depends(_require("operator"))]
Line = Annotated[Caller, Depends(_require("line"))]
Admin = Annotated[Caller, Depends(_require("admin"))]

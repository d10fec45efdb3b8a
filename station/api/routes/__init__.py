"""Every REST router of the station, one module per resource.

To add a resource, write ``station/api/routes/<name>.py`` exposing ``router``
(a :class:`fastapi.APIRouter`) and add its name to :data:`ROUTE_MODULES`; the
app factory includes them in this order.
"""

from __future__ import annotations

import importlib

from fastapi import APIRouter

ROUTE_MODULES: list[str] = [
    "health",
    "system",
    "recipes",
    "jobs",
    "results",
    "events",
    "sim",
    "calibration",
    "dashboard",
    "tokens",
    "webhooks",
    "replays",
]


def routers() -> list[APIRouter]:
    """The routers of :data:`ROUTE_MODULES`, imported now (not at package import)."""
    return [importlib.import_module(f"{__name__}.{name}").router for name in ROUTE_MODULES]

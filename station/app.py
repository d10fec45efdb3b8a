"""The app factory: ``create_app(settings)`` → a FastAPI app whose lifespan owns the station.

No module-level singletons: the :class:`~station.runtime.Station` (devices,
background tasks, store) is created when the app starts and closed when it
stops, and routes reach it through ``request.app.state.station``. Tests create
as many apps as they like and pass fakes through ``station_kwargs``.
"""

from __future__ import annotations

import asyncio
from contextlib import asynccontextmanager
from typing import Any

from fastapi import Depends, FastAPI

from station.api.docs import install_docs
from station.api.errors import BodyLimit, FiniteJson, install_error_handlers
from station.api.openapi import install_openapi
from station.api.query import forbid_unknown_query
from station.api.routes import routers
from station.line.lineio import LineInterfaces
from station.runtime import Station
from station.settings import Settings, load_settings

__all__ = ["create_app"]


def create_app(settings: Settings | None = None, **station_kwargs: Any) -> FastAPI:
    """Build the station's ASGI app.

    Parameters
    ----------
    settings : Settings, optional
        Defaults to :func:`station.settings.load_settings` (``config/station.yaml`` + env).
    **station_kwargs
        Passed to :class:`~station.runtime.Station` (``devices=``, ``bench=``,
        ``http_transport=`` for tests).
    """
    settings = settings or load_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        station = Station(settings, **station_kwargs)
        app.state.station = station
        app.state.loop = asyncio.get_running_loop()
        app.state.line = line = LineInterfaces(station)  # OPC UA + PLC handshake, if enabled
        try:
            await station.start()
            await line.start()
            yield
        finally:
            await line.stop()
            await station.stop()

    app = FastAPI(
        title="Light-field inspection station",
        version="0.1.0",
        description="REST API of the inspection station (concepts after OPC UA for Machine "
        "Vision, OPC 40100-1). Authenticate with `Authorization: Bearer <token>`.",
        lifespan=lifespan,
        docs_url=None, redoc_url=None,  # served with local assets (station/api/docs.py)
        dependencies=[Depends(forbid_unknown_query)],  # ?unknown= → 422, not ignored
    )
    app.state.settings = settings
    install_error_handlers(app)
    for router in routers():
        app.include_router(router)
    install_openapi(app)  # the one error shape and every error status, per operation
    install_docs(app)
    app.add_middleware(FiniteJson)
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes)  # outermost
    return app

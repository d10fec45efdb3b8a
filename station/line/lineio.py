"""The line's interfaces besides REST: the OPC UA server and the Modbus TCP PLC handshake.

:class:`LineInterfaces` is created by the app's lifespan after the station has
started and stopped before it stops. It owns what the two interfaces share and
REST does not need — the *selected* recipe (OPC 40100 SelectRecipe, the PLC's
recipe number) — and one subscription to the station's event bus, which it
fans out to both servers (a ``ResultReady`` is read from the store once and
handed to both). Neither server keeps station logic of its own: every action
is a call on the same :class:`~station.runtime.Station` the REST routes use.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import Any, Protocol

from station.events import Event

__all__ = ["LineInterfaces"]

log = logging.getLogger("station.line")


class _Sink(Protocol):
    async def on_event(self, event: Event, result: dict[str, Any] | None) -> None: ...
    async def on_selected(self, recipe_id: str | None) -> None: ...
    async def start(self) -> None: ...
    async def stop(self) -> None: ...


class LineInterfaces:
    """OPC UA and Modbus servers of one station (each only when enabled in the settings)."""

    def __init__(self, station: Any) -> None:
        self.station = station
        self.selected_recipe: str | None = None
        self.opcua: Any = None
        self.modbus: Any = None
        self._queue: asyncio.Queue[Event] | None = None
        self._pump: asyncio.Task | None = None

    @property
    def sinks(self) -> list[_Sink]:
        return [s for s in (self.opcua, self.modbus) if s is not None]

    async def start(self) -> None:
        s = self.station.settings
        if not (s.opcua.enabled or s.plc.modbus.enabled):
            return
        # Subscribe before the servers answer, so no event between start and pump is lost.
        self._queue = self.station.events.subscribe()
        try:
            if s.opcua.enabled:
                from station.line.opcua import OpcUaServer

                self.opcua = OpcUaServer(self.station, self)
                await self.opcua.start()
            if s.plc.modbus.enabled:
                from station.line.plc import ModbusHandshake

                self.modbus = ModbusHandshake(self.station, self)
                await self.modbus.start()
        except BaseException:
            await self.stop()
            raise
        self._pump = asyncio.create_task(self._run(), name="station:line-events")

    async def stop(self) -> None:
        if self._pump is not None:
            self._pump.cancel()
            await asyncio.gather(self._pump, return_exceptions=True)
            self._pump = None
        for sink in self.sinks:
            try:
                await sink.stop()
            except Exception:
                log.exception("stopping %s failed", type(sink).__name__)
        self.opcua = self.modbus = None
        if self._queue is not None:
            self.station.events.unsubscribe(self._queue)
            self._queue = None

    async def select(self, recipe_id: str) -> None:
        """Select ``recipe_id`` for jobs that name no recipe (404 when it does not exist)."""
        self.station.book.get(recipe_id)
        self.selected_recipe = recipe_id
        for sink in self.sinks:
            await sink.on_selected(recipe_id)

    async def _run(self) -> None:
        assert self._queue is not None
        while True:
            event = await self._queue.get()
            result = None
            if event.type == "ResultReady":
                with contextlib.suppress(Exception):  # a vanished row still ends the handshake
                    result = await self.station.result(event.data["job_id"])
            for sink in self.sinks:
                try:
                    await sink.on_event(event, result)
                except Exception:  # one interface's trouble must not starve the other
                    log.exception("%s could not handle %s", type(sink).__name__, event.type)

"""The station's state published into the OPC UA address space: variables and events.

Every variable is written from the station's event bus (:meth:`Publisher.on_event`,
called by :class:`~station.line.lineio.LineInterfaces` for each event), so OPC UA, REST and the
dashboard see one state; nothing here caches a state machine of its own. The bus's
``ConditionRaised`` is also emitted as a ``StationConditionEventType`` event and its
``ResultReady`` as a ``ResultReadyEventType`` event (with ``LastResult`` written first, so a
client reading on the event reads the matching result).
"""

from __future__ import annotations

import datetime
import logging
from typing import Any

from station.events import Event
from station.line.opcua.address_space import LAST_RESULT, AddressSpace
from station.state import State

__all__ = ["Publisher"]

log = logging.getLogger("station.line.opcua")

#: The OPC 40100 top state of the station's states that are not operational.
_TOP = {State.PREOPERATIONAL: "Preoperational", State.HALTED: "Halted", State.ERROR: "Error"}

#: Station actions listed in AllowedActions (the REST ``allowed_actions`` names).
_ALLOWED = ("prepare", "run_job", "start_continuous", "stop_continuous", "abort", "halt",
            "reset")


class Publisher:
    """Writes the VisionSystem's variables and emits its events."""

    def __init__(self, station: Any, line: Any, space: AddressSpace) -> None:
        self.station = station
        self.line = line
        self.space = space
        #: ``LastResult.SequenceNumber`` of the last result published (wraps at 2**32).
        self.sequence = 0
        self.result_events: Any = None  # asyncua event generators, set once built
        self.condition_events: Any = None

    async def error(self, text: str) -> None:
        """A refused method call: logged and shown in ``Diagnostics.LastMethodError``."""
        log.info("OPC UA method refused: %s", text)
        await self.space.set("VisionSystem.Diagnostics.LastMethodError", text[:1000])

    # ------------------------------------------------------------------ variables
    async def refresh_state(self) -> None:
        st, put = self.station, self.space.set
        state = st.sm.state
        p = "VisionSystem.VisionStateMachine."
        await put(p + "CurrentState", _TOP.get(state, "Operational"))
        await put(p + "OperationalState", state.value if state.operational else "")
        await put(p + "StationState", state.value)
        await put(p + "AllowedActions", sorted(a for a in _ALLOWED if st.sm.allowed(a)))
        p = "VisionSystem.SystemState."
        await put(p + "Ready", bool(st.ready))
        await put(p + "Devices", sorted(st.devices))
        conds = [f"{c.device or 'station'}/{c.code}: {c.text}" for c in st.sm.conditions]
        await put(p + "ActiveConditions", conds)
        await put(p + "ConditionCount", len(conds))

    async def refresh_recipes(self) -> None:
        book, put = self.station.book, self.space.set
        ids = sorted(book.recipes)
        p = "VisionSystem.RecipeManagement."
        await put(p + "Recipes", ids)
        await put(p + "PreparedRecipes", [r for r in ids if book.is_prepared(r)])
        await put(p + "SelectedRecipe", self.line.selected_recipe or "")
        prog = [f"{r}: {v.get('state')}" + (f" {v['done']}/{v['total']}" if "done" in v
                                             and v.get("state") == "preparing" else "")
                + (f" ({v['error']})" if v.get("error") else "")
                for r, v in sorted(book.progress.items())]
        await put(p + "PrepareProgress", "; ".join(prog)[:2000])

    async def refresh_all(self) -> None:
        await self.refresh_state()
        await self.refresh_recipes()

    # ------------------------------------------------------------------ bus → address space
    async def on_selected(self, recipe_id: str | None) -> None:
        await self.space.set("VisionSystem.RecipeManagement.SelectedRecipe", recipe_id or "")

    async def on_event(self, event: Event, result: dict[str, Any] | None) -> None:
        t = event.type
        if t == "StateChanged":
            d = event.data
            transition = f"{d.get('old')} -> {d.get('new')}: {d.get('reason', '')}"
            await self.space.set("VisionSystem.VisionStateMachine.LastTransition",
                                 transition[:1000])
            await self.refresh_state()
        elif t == "ConditionRaised":
            await self.refresh_state()
            ev = self.condition_events.event
            ev.Code = str(event.data.get("code", ""))
            ev.Device = str(event.data.get("device") or "station")
            ev.Text = str(event.data.get("text", ""))[:1000]
            ev.Severity = 800
            await self.condition_events.trigger(message=f"{ev.Device}: {ev.Text}"[:1000])
        elif t.startswith("Recipe"):
            await self.refresh_recipes()
            await self.refresh_state()
        elif t == "ResultReady":
            await self._result_ready(event, result)

    async def _result_ready(self, event: Event, result: dict[str, Any] | None) -> None:
        d = event.data
        content = (result or {}).get("content") or {}
        recipe = (content.get("recipe") or {}).get("id") or (result or {}).get("recipe_id") or ""
        self.sequence = (self.sequence + 1) & 0xFFFFFFFF
        values = {
            "ResultId": d["job_id"], "PartId": str(d.get("part_id") or ""),
            "RecipeId": str(recipe), "ResultState": str(d.get("result_state") or ""),
            "Verdict": str(d.get("verdict") or ""),
            "DefectCount": len(content.get("defects") or []),
            "Reason": str(d.get("reason") or "")[:1000], "SequenceNumber": self.sequence,
        }
        for k, v in values.items():
            await self.space.set(LAST_RESULT + k, v)
        await self.space.set(LAST_RESULT + "Timestamp",
                             datetime.datetime.fromtimestamp(event.ts, datetime.UTC))
        ev = self.result_events.event
        for k, v in values.items():
            setattr(ev, k, v)
        ev.Severity = 100 if values["Verdict"] == "OK" else 500
        await self.result_events.trigger(
            message=f"{values['PartId']}: {values['Verdict'] or values['ResultState']}")

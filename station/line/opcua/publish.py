"""The station's state published into the OPC UA address space: variables and events.

Every variable is written from the station's event bus (:meth:`Publisher.on_event`, called by
:class:`~station.line.lineio.LineInterfaces` for each event) and re-read once a second by the
server's housekeeping (:meth:`Publisher.refresh_state`: readiness — the end of the kernels'
warm-up — changes without an event); only changed values are written. Nothing here caches a
state machine of its own. The bus's ``ResultReady`` is emitted as the spec's
``ResultReadyEventType`` (the ``ResultDataType`` fields as event fields; ``Results/LastResult``
and the flat ``Station.LastResult`` written first, so a client reading on the event reads the
matching result) and ``ConditionRaised`` as a ``StationConditionEventType``.
"""

from __future__ import annotations

import datetime
import logging
from importlib import metadata
from typing import Any

from asyncua import ua

from station.events import Event
from station.line import figures
from station.line.opcua import spec
from station.line.opcua.address_space import (
    LAST_RESULT,
    RESULT_CHILDREN,
    RESULTS_LAST,
    STATION,
    AddressSpace,
)

__all__ = ["Publisher", "figure_values"]

log = logging.getLogger("station.line.opcua")

#: Station actions listed in AllowedActions (the REST ``allowed_actions`` names).
_ALLOWED = ("prepare", "run_job", "start_continuous", "stop_continuous", "abort", "halt",
            "reset")
_SM = "VisionSystem.VisionStateMachine."

_X, _V = ua.VariantType.ExtensionObject, ua.VariantType
#: ResultReadyEventType's ResultDataType fields (OPC 40100-1 8.3.8.4) and their variant types.
_EVENT_FIELDS = (("ResultId", _X), ("IsPartial", _V.Boolean), ("IsSimulated", _V.Boolean),
                 ("ResultState", _V.Int32), ("MeasId", _X), ("PartId", _X),
                 ("ExternalRecipeId", _X), ("InternalRecipeId", _X), ("ProductId", _X),
                 ("ExternalConfigurationId", _X), ("InternalConfigurationId", _X),
                 ("JobId", _X), ("CreationTime", _V.DateTime), ("ProcessingTimes", _X),
                 ("ResultContent", _V.Variant))


#: ``Station.LastResult`` figure variable → key of :func:`station.line.figures.optics_figures`.
_OPTICS_VARS = {"OpticsMeasured": "measured", "OpticsInTolerance": "in_tolerance",
                "FocalLength_mm": "focal_mm", "Power_dpt": "power_dpt",
                "PowerError_pct": "power_error_pct", "Decenter_mm": "decenter_mm",
                "DecenterX_mm": "decenter_x_mm", "DecenterY_mm": "decenter_y_mm",
                "TiltX_deg": "tilt_x_deg", "TiltY_deg": "tilt_y_deg",
                "ResidualRms_mrad": "residual_rms_mrad"}


def figure_values(content: dict[str, Any]) -> dict[str, Any]:
    """The ``Station.LastResult`` figure variables (``FIGURE_FIELDS``) of a result's content:
    the defects' classes and counts per class, the lens metrology."""
    o = figures.optics_figures(content)
    out: dict[str, Any] = {"DefectClasses": figures.defect_classes(content)}
    out.update({f"{c.capitalize()}Count": n for c, n in figures.class_counts(content).items()})
    out.update({var: o[key] for var, key in _OPTICS_VARS.items()})
    return out


def _version() -> str:
    try:
        return metadata.version("lfinspect")
    except metadata.PackageNotFoundError:
        return "dev"


class Publisher:
    """Writes the instance's variables and emits its events."""

    def __init__(self, station: Any, line: Any, space: AddressSpace) -> None:
        self.station = station
        self.line = line
        self.space = space
        #: ``Station.LastResult.SequenceNumber`` of the last result published (wraps at 2**32).
        self.sequence = 0
        self.result_events: Any = None  # asyncua event generators, set once built
        self.condition_events: Any = None
        self.configuration = f"lfinspect-{station.settings.mode}-{_version()}"

    def spec_result(self, result: dict[str, Any]) -> Any:
        """A REST result as the spec's ``ResultDataType``."""
        return spec.result_data(result, configuration=self.configuration,
                                simulated=self.station.settings.mode == "simulator")

    async def error(self, text: str) -> None:
        """A refused method call: logged and shown in ``Station.LastMethodError``."""
        log.info("OPC UA method refused: %s", text)
        await self.space.set(STATION + "LastMethodError", text[:1000])

    async def safety(self, triggered: bool, text: str) -> None:
        p = "VisionSystem.SafetyStateManagement."
        await self.space.set(p + "VisionSafetyTriggered", triggered)
        await self.space.set(p + "VisionSafetyInformation", text)

    # ------------------------------------------------------------------ variables
    async def refresh_state(self) -> None:
        st, put = self.station, self.space.set
        state = st.sm.state
        top = spec.top_state(state)
        await put(_SM + "CurrentState", ua.LocalizedText(top))
        await put(_SM + "CurrentState.Id", self.space.state_ids[top])
        auto = spec.automatic_state(state)
        await put(_SM + "AutomaticModeStateMachine.CurrentState", ua.LocalizedText(auto))
        await put(_SM + "AutomaticModeStateMachine.CurrentState.Id",
                  self.space.state_ids[auto] if auto else ua.NodeId())
        preparing = any(v.get("state") == "preparing" for v in st.book.progress.values())
        value, text = spec.system_state(state, preparing=preparing, ready=bool(st.ready))
        await put("VisionSystem.SystemState", spec.system_state_description(value, text))
        await put(STATION + "StationState", state.value)
        await put(STATION + "AllowedActions", sorted(a for a in _ALLOWED if st.sm.allowed(a)))
        await put(STATION + "Ready", bool(st.ready))
        await put(STATION + "Devices", sorted(st.devices))
        conds = [f"{c.device or 'station'}/{c.code}: {c.text}" for c in st.sm.conditions]
        await put(STATION + "ActiveConditions", conds)
        await put(STATION + "ConditionCount", len(conds))

    async def refresh_recipes(self) -> None:
        book, put = self.station.book, self.space.set
        ids = sorted(book.recipes)
        await put(STATION + "Recipes", ids)
        await put(STATION + "PreparedRecipes", [r for r in ids if book.is_prepared(r)])
        await put(STATION + "SelectedRecipe", self.line.selected_recipe or "")
        prog = [f"{r}: {v.get('state')}" + (f" {v['done']}/{v['total']}" if "done" in v
                                             and v.get("state") == "preparing" else "")
                + (f" ({v['error']})" if v.get("error") else "")
                for r, v in sorted(book.progress.items())]
        await put(STATION + "PrepareProgress", "; ".join(prog)[:2000])

    async def refresh_all(self) -> None:
        await self.refresh_state()
        await self.refresh_recipes()

    # ------------------------------------------------------------------ bus → address space
    async def on_selected(self, recipe_id: str | None) -> None:
        await self.space.set(STATION + "SelectedRecipe", recipe_id or "")

    async def on_event(self, event: Event, result: dict[str, Any] | None) -> None:
        t = event.type
        if t == "StateChanged":
            d = event.data
            transition = f"{d.get('old')} -> {d.get('new')}: {d.get('reason', '')}"
            await self.space.set(STATION + "LastTransition", transition[:1000])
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
        r = dict(result or {})
        r.setdefault("job_id", d["job_id"])
        r.setdefault("part_id", d.get("part_id"))
        r.setdefault("result_state", d.get("result_state"))
        content = r.get("content") or {}
        self.sequence = (self.sequence + 1) & 0xFFFFFFFF
        flat = {
            "ResultId": d["job_id"], "PartId": str(d.get("part_id") or ""),
            "RecipeId": str(r.get("recipe_id") or ""),
            "ResultState": str(d.get("result_state") or ""),
            "Verdict": str(d.get("verdict") or ""),
            "DefectCount": len(content.get("defects") or []),
            "Reason": str(d.get("reason") or "")[:1000], "SequenceNumber": self.sequence,
        }
        for k, v in {**flat, **figure_values(content)}.items():
            await self.space.set(LAST_RESULT + k, v)
        await self.space.set(LAST_RESULT + "Timestamp",
                             datetime.datetime.fromtimestamp(event.ts, datetime.UTC))
        data = self.spec_result(r)
        await self.space.set(RESULTS_LAST, data)
        for name, _ in RESULT_CHILDREN:
            await self.space.set(f"{RESULTS_LAST}.{name}", getattr(data, name))
        ev = self.result_events.event
        for name, vtype in _EVENT_FIELDS:
            setattr(ev, name, getattr(data, name))
            # The nodeset's event properties carry no value, so asyncua knows no variant
            # type for them (it takes the type from the declaration's value).
            ev.data_types[name] = vtype
        ev.Severity = 100 if flat["Verdict"] == "OK" else 500
        await self.result_events.trigger(
            message=f"{flat['PartId']}: {flat['Verdict'] or flat['ResultState']}")

"""The station's results and states in OPC 40100-1 terms (the MachineVision nodeset's types).

Pure conversions, no server: a REST result (``GET /api/v1/results/{id}``) → the spec's
``ResultDataType``; the station's :class:`~station.state.State` → the spec's top state,
automatic-mode state and ``SystemStateDataType``. The structure classes (``ua.ResultDataType``,
``ua.PartIdDataType``, …) exist once the nodeset is loaded
(:func:`station.line.opcua.nodeset.load`), so every function here runs after that.

``ResultContent`` (``BaseDataType[]``, the spec's slot for system-specific result data) holds
``KeyValuePair`` entries (OPC 10000-5, base namespace), so a generic client reads them without
knowing our namespace: ``Verdict`` (String ``OK``/``NOK``/empty), ``DefectCount`` (UInt32,
where the content lists defects), ``Reason`` (String) and ``ResultJson`` (String: the REST
result's ``content`` as JSON, so keys other releases add — ``optics``, each defect's
``class`` — flow through unchanged).
"""

from __future__ import annotations

import datetime
import json
from typing import Any

from asyncua import ua as _ua

from station.state import State

__all__ = ["RESULT_STATE", "SYSTEM_STATE", "automatic_state", "content_pairs", "ident",
           "result_data", "system_state", "system_state_description", "top_state"]

#: REST ``result_state`` → ResultStateDataType (OPC 40100-1 12.19).
RESULT_STATE = {"Completed": 1, "Processing": 2, "Aborted": 3, "Failed": 4}

#: The station's state → SystemStateDataType (PRD 1, SBY 2, ENG 3, SDT 4, UDT 5), with why.
SYSTEM_STATE: dict[State, tuple[int, str]] = {
    State.SINGLE_EXECUTION: (1, "production: inspecting a part"),
    State.CONTINUOUS_EXECUTION: (1, "production: continuous inspection"),
    State.READY: (2, "stand-by: ready for a job"),
    State.INITIALIZED: (3, "engineering: no recipe prepared (teach one: PrepareRecipe)"),
    State.PREOPERATIONAL: (4, "scheduled downtime: starting up (devices connecting, "
                              "kernels warming)"),
    State.HALTED: (4, "scheduled downtime: halted on command (Reset to resume)"),
    State.ERROR: (5, "unscheduled downtime: a device fault (see ActiveConditions)"),
}

#: asyncua's ``ua`` module; the MachineVision structures are added to it at run time.
ua: Any = _ua

_MAX_JSON = 1_000_000
_EPOCH = datetime.datetime(1970, 1, 1, tzinfo=datetime.UTC)


def top_state(state: State) -> str:
    """The VisionStateMachine's state: Preoperational, Operational, Halted or Error."""
    if state.operational:
        return "Operational"
    return state.value


def automatic_state(state: State) -> str | None:
    """The AutomaticModeStateMachine's state (None outside Operational)."""
    return state.value if state.operational else None


def system_state(state: State, *, preparing: bool, ready: bool) -> tuple[int, str]:
    """``(SystemStateDataType value, description)``; teaching is engineering (ENG), and an
    operational station that is not ready yet (kernels warming) is scheduled downtime."""
    if preparing and state in (State.READY, State.INITIALIZED):
        return 3, "engineering: teaching a recipe (PrepareRecipe)"
    if state.operational and not ready:
        return 4, "scheduled downtime: warming up (kernels compiling)"
    return SYSTEM_STATE[state]


def system_state_description(value: int, text: str) -> Any:
    """The spec's ``SystemStateDescriptionDataType``."""
    return ua.SystemStateDescriptionDataType(State=ua.SystemStateDataType(value),
                                             StateDescription=text)


def ident(cls_name: str, value: str, **extra: Any) -> Any:
    """A ``<cls_name>`` id structure (``PartIdDataType``, ``JobIdDataType`` …) with ``Id``."""
    return getattr(ua, cls_name)(Id=value, **extra)


def _time(ts: float | None) -> datetime.datetime:
    return datetime.datetime.fromtimestamp(ts, datetime.UTC) if ts else _EPOCH


def _pair(key: str, value: ua.Variant) -> Any:
    return ua.KeyValuePair(Key=ua.QualifiedName(key, 0), Value=value)


def content_pairs(result: dict[str, Any]) -> list[ua.Variant]:
    """``ResultContent``: Verdict, DefectCount (where defects are listed), Reason, ResultJson."""
    content = result.get("content") or {}
    pairs = [_pair("Verdict", ua.Variant(str(content.get("verdict") or ""), ua.VariantType.String))]
    if isinstance(content.get("defects"), list):
        pairs.append(_pair("DefectCount", ua.Variant(len(content["defects"]),
                                                     ua.VariantType.UInt32)))
    pairs.append(_pair("Reason", ua.Variant(str(content.get("reason") or "")[:1000],
                                            ua.VariantType.String)))
    text = json.dumps(content, default=str, separators=(",", ":"))
    if len(text) > _MAX_JSON:
        text = json.dumps({"truncated": True, "bytes": len(text)})
    pairs.append(_pair("ResultJson", ua.Variant(text, ua.VariantType.String)))
    return [ua.Variant(p, ua.VariantType.ExtensionObject) for p in pairs]


def result_data(result: dict[str, Any], *, configuration: str, simulated: bool) -> Any:
    """The REST result as the spec's ``ResultDataType``.

    ``ResultId`` and ``JobId`` are both the job id (one result per job); the recipe is both
    the external and the internal recipe id (``Version`` = the recipe version); the
    configuration id is the station's (``configuration``: mode and software version).
    """
    content = result.get("content") or {}
    recipe = str(result.get("recipe_id") or (content.get("recipe") or {}).get("id") or "")
    version = str(result.get("recipe_version") or "")
    timings = content.get("timings_s") or {}
    acq, proc = timings.get("acquisition"), timings.get("processing")
    created, finished = result.get("created_at"), result.get("finished_at")
    times = ua.ProcessingTimesDataType(
        StartTime=_time(created), EndTime=_time(finished or created),
        AcquisitionDuration=None if acq is None else float(acq) * 1000.0,
        ProcessingDuration=None if proc is None else float(proc) * 1000.0)
    job = str(result.get("job_id") or "")
    meas = result.get("meas_id")
    return ua.ResultDataType(
        ResultId=ident("ResultIdDataType", job),
        HasTransferableDataOnFile=False,
        IsPartial=False,
        IsSimulated=simulated,
        ResultState=RESULT_STATE.get(str(result.get("result_state")), 0),
        MeasId=ident("MeasIdDataType", str(meas)) if meas else None,
        PartId=ident("PartIdDataType", str(result.get("part_id") or "")),
        ExternalRecipeId=ident("RecipeIdExternalDataType", recipe),
        InternalRecipeId=ident("RecipeIdInternalDataType", recipe, Version=version or None),
        ProductId=None,
        ExternalConfigurationId=None,
        InternalConfigurationId=ident("ConfigurationIdDataType", configuration),
        JobId=ident("JobIdDataType", job),
        CreationTime=_time(finished or created),
        ProcessingTimes=times,
        ResultContent=content_pairs(result))

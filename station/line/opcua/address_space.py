"""The station's OPC UA address space: a ``VisionSystem`` object after OPC 40100-1.

Structure (namespace ``urn:lfinspect:station``, string node ids = the browse
path below Objects, e.g. ``ns=<idx>;s=VisionSystem.VisionStateMachine.Halt``)::

    VisionSystem
      VisionStateMachine   CurrentState, OperationalState, StationState, AllowedActions,
                           LastTransition; methods StartSingleJob, StartContinuous, Stop,
                           Abort, Halt, Reset
      RecipeManagement     Recipes, PreparedRecipes, SelectedRecipe, PrepareProgress;
                           methods GetRecipeList, PrepareRecipe, UnprepareRecipe, SelectRecipe
      ResultManagement     LastResult{ResultId, PartId, RecipeId, ResultState, Verdict,
                           DefectCount, Reason, SequenceNumber, Timestamp}; GetResultById
      SystemState          Mode, Ready, Devices, ActiveConditions, ConditionCount
      Diagnostics          LastMethodError
    events (emitted by VisionSystem): ResultReadyEventType, StationConditionEventType

This module declares the nodes — each method with its role, its arguments and their
descriptions — and binds the methods to the handlers of :mod:`station.line.opcua.methods`;
:mod:`station.line.opcua.publish` writes the variables and emits the events.
"""

from __future__ import annotations

import datetime
from dataclasses import dataclass
from typing import Any

from asyncua import Server, ua

from station.line.opcua.methods import Methods

__all__ = ["LAST_RESULT", "NS_URI", "AddressSpace", "VisionSystem", "build"]

NS_URI = "urn:lfinspect:station"
LAST_RESULT = "VisionSystem.ResultManagement.LastResult."


def _arg(name: str, vtype: ua.VariantType, text: str, array: bool = False) -> ua.Argument:
    a = ua.Argument()
    a.Name = name
    a.DataType = ua.NodeId(ua.Int32(vtype.value))
    a.ValueRank = 1 if array else -1
    a.ArrayDimensions = [0] if array else []
    a.Description = ua.LocalizedText(text)
    return a


class AddressSpace:
    """The station's namespace: nodes by browse path, and the variables to write."""

    def __init__(self) -> None:
        self.idx = 0
        #: browse path → (variable node, its variant type)
        self.nodes: dict[str, Any] = {}

    def nid(self, path: str) -> ua.NodeId:
        return ua.NodeId(ua.String(path), ua.Int16(self.idx))

    def qname(self, name: str) -> ua.QualifiedName:
        return ua.QualifiedName(name, self.idx)

    async def obj(self, parent, path: str):
        return await parent.add_object(self.nid(path), self.qname(path.rsplit(".", 1)[-1]))

    async def var(self, parent, path: str, value: Any, vtype: ua.VariantType) -> None:
        name = path.rsplit(".", 1)[-1]
        node = await parent.add_variable(self.nid(path), self.qname(name),
                                         ua.Variant(value, vtype))
        self.nodes[path] = (node, vtype)

    async def set(self, path: str, value: Any) -> None:
        node, vtype = self.nodes[path]
        await node.write_value(ua.Variant(value, vtype))


@dataclass
class VisionSystem:
    """The built ``VisionSystem`` object and the generators of the events it emits."""

    node: Any
    result_events: Any
    condition_events: Any


async def build(srv: Server, space: AddressSpace, methods: Methods, *, mode: str
                ) -> VisionSystem:
    """Register the namespace and build the VisionSystem below Objects."""
    space.idx = await srv.register_namespace(NS_URI)
    V = ua.VariantType
    S = V.String

    async def method(parent, path: str, needed: str, fn, inputs: list[ua.Argument],
                     outputs: list[ua.Argument], text: str) -> None:
        name = path.rsplit(".", 1)[-1]
        node = await parent.add_method(space.nid(path), space.qname(name),
                                       methods.guarded(name, needed, fn, len(inputs)),
                                       inputs, outputs)
        await node.write_attribute(ua.AttributeIds.Description,
                                   ua.DataValue(ua.Variant(ua.LocalizedText(text))))

    vs = await space.obj(srv.nodes.objects, "VisionSystem")

    sm = await space.obj(vs, "VisionSystem.VisionStateMachine")
    p = "VisionSystem.VisionStateMachine."
    await space.var(sm, p + "CurrentState", "Preoperational", S)
    await space.var(sm, p + "OperationalState", "", S)
    await space.var(sm, p + "StationState", "Preoperational", S)
    await space.var(sm, p + "AllowedActions", [], S)
    await space.var(sm, p + "LastTransition", "", S)
    await method(sm, p + "StartSingleJob", "line", methods.start_single_job,
                 [_arg("RecipeId", S, "recipe; empty: the selected recipe"),
                  _arg("PartId", S, "part id; empty: one is generated"),
                  _arg("MeasId", S, "measurement id (optional)")],
                 [_arg("JobId", S, "the job (= result id)")],
                 "Queue one inspection (REST POST /api/v1/jobs).")
    await method(sm, p + "StartContinuous", "line", methods.start_continuous,
                 [_arg("RecipeId", S, "recipe; empty: the selected recipe"),
                  _arg("PartPrefix", S, "part id prefix; empty: 'cont'")], [],
                 "Enter ContinuousExecution (REST POST /api/v1/system/continuous).")
    await method(sm, p + "Stop", "line", methods.stop, [], [],
                 "Leave ContinuousExecution (REST DELETE /api/v1/system/continuous).")
    await method(sm, p + "Abort", "line", methods.abort, [],
                 [_arg("AbortedJobs", V.UInt32, "queued jobs ended Aborted")],
                 "Stop continuous mode and abort queued jobs; the part in "
                 "acquisition or processing is finished.")
    await method(sm, p + "Halt", "line", methods.halt, [], [],
                 "Halt: devices safe (laser off), pending jobs aborted.")
    await method(sm, p + "Reset", "line", methods.reset, [], [],
                 "Leave Error/Halted once the faulted devices answer again.")

    rm = await space.obj(vs, "VisionSystem.RecipeManagement")
    p = "VisionSystem.RecipeManagement."
    await space.var(rm, p + "Recipes", [], S)
    await space.var(rm, p + "PreparedRecipes", [], S)
    await space.var(rm, p + "SelectedRecipe", "", S)
    await space.var(rm, p + "PrepareProgress", "", S)
    rid = _arg("RecipeId", S, "recipe id")
    await method(rm, p + "GetRecipeList", "operator", methods.get_recipe_list, [],
                 [_arg("RecipeIds", S, "every recipe", array=True),
                  _arg("IsPrepared", V.Boolean, "per recipe", array=True)],
                 "Every recipe and whether it is prepared.")
    await method(rm, p + "PrepareRecipe", "line", methods.prepare, [rid],
                 [_arg("IsCompleted", V.Boolean, "false: teaching runs; watch "
                       "PreparedRecipes / PrepareProgress")],
                 "Teach the recipe (REST POST /api/v1/recipes/{id}/prepare).")
    await method(rm, p + "UnprepareRecipe", "line", methods.unprepare, [rid], [],
                 "Forget what the recipe was taught.")
    await method(rm, p + "SelectRecipe", "line", methods.select, [rid], [],
                 "Select the recipe for jobs that name none (OPC UA, PLC).")

    res = await space.obj(vs, "VisionSystem.ResultManagement")
    last = await space.obj(res, LAST_RESULT.rstrip("."))
    for name, default, vt in (("ResultId", "", S), ("PartId", "", S), ("RecipeId", "", S),
                              ("ResultState", "", S), ("Verdict", "", S),
                              ("DefectCount", 0, V.UInt32), ("Reason", "", S),
                              ("SequenceNumber", 0, V.UInt32),
                              ("Timestamp", datetime.datetime(1970, 1, 1, tzinfo=datetime.UTC),
                               V.DateTime)):
        await space.var(last, LAST_RESULT + name, default, vt)
    await method(res, "VisionSystem.ResultManagement.GetResultById", "operator",
                 methods.get_result,
                 [_arg("ResultId", S, "job id")],
                 [_arg("ResultState", S, "Processing, Completed, Failed, Aborted"),
                  _arg("Verdict", S, "OK, NOK or empty"),
                  _arg("DefectCount", V.UInt32, "defects found"),
                  _arg("ResultJson", S, "the REST result as JSON")],
                 "One result (REST GET /api/v1/results/{id}).")

    ss = await space.obj(vs, "VisionSystem.SystemState")
    p = "VisionSystem.SystemState."
    await space.var(ss, p + "Mode", mode, S)
    await space.var(ss, p + "Ready", False, V.Boolean)
    await space.var(ss, p + "Devices", [], S)
    await space.var(ss, p + "ActiveConditions", [], S)
    await space.var(ss, p + "ConditionCount", 0, V.UInt32)
    diag = await space.obj(vs, "VisionSystem.Diagnostics")
    await space.var(diag, "VisionSystem.Diagnostics.LastMethodError", "", S)

    result_type = await srv.create_custom_event_type(
        space.idx, "ResultReadyEventType",
        ua.ObjectIds.BaseEventType,
        [("ResultId", V.String), ("PartId", V.String), ("RecipeId", V.String),
         ("ResultState", V.String), ("Verdict", V.String), ("DefectCount", V.UInt32),
         ("Reason", V.String), ("SequenceNumber", V.UInt32)])
    condition_type = await srv.create_custom_event_type(
        space.idx, "StationConditionEventType",
        ua.ObjectIds.BaseEventType,
        [("Code", V.String), ("Device", V.String), ("Text", V.String)])
    return VisionSystem(node=vs,
                        result_events=await srv.get_event_generator(result_type, vs),
                        condition_events=await srv.get_event_generator(condition_type, vs))

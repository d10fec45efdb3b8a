"""The station's OPC UA address space: a ``VisionSystemType`` instance of OPC 40100-1.

Built from the official MachineVision nodeset (:mod:`station.line.opcua.nodeset`). Below
Objects, in the station's namespace ``urn:lfinspect:station`` with string node ids = the
browse path (the spec's children carry MachineVision browse names)::

    VisionSystem                         VisionSystemType; emits ResultReadyEventType
      VisionStateMachine                 CurrentState{Id}; Halt, Reset (Cause, CauseDescription)
        AutomaticModeStateMachine        CurrentState{Id}; StartSingleJob, StartContinuous
                                         (MeasId, PartId, RecipeId, ProductId, Parameters),
                                         Stop, Abort
      RecipeManagement                   GetRecipeListFiltered, PrepareRecipe, UnprepareRecipe
      ResultManagement                   GetResultById, GetResultComponentsById,
                                         GetResultListFiltered; Results/LastResult (ResultType)
      SafetyStateManagement              ReportSafetyState; VisionSafetyTriggered, …Information
      SystemState                        SystemStateDescriptionDataType (PRD/SBY/ENG/SDT/UDT)
      Station                            the station's own flat view for PLCs (String/Boolean
                                         variables, SelectRecipe, LastResult.*, LastMethodError;
                                         LastResult has class counts and lens figures)

What the spec has and this server leaves out, and why: ``docs/opcua.md``. Methods are bound
to the handlers of :mod:`station.line.opcua.methods`; :mod:`station.line.opcua.publish`
writes the variables and emits the events.
"""

from __future__ import annotations

import datetime
from dataclasses import dataclass
from typing import Any

from asyncua import Server, ua
from asyncua.common.instantiate_util import instantiate

from station.line.figures import CLASSES
from station.line.opcua.methods import Methods
from station.line.opcua.nodeset import load, type_node

__all__ = ["FIGURE_FIELDS", "LAST_RESULT", "NS_URI", "RESULTS_LAST", "RESULT_CHILDREN",
           "STATION", "AddressSpace", "VisionSystem", "build"]

NS_URI = "urn:lfinspect:station"
STATION = "VisionSystem.Station."
LAST_RESULT = STATION + "LastResult."
#: ``ResultManagement/Results/LastResult`` (a ``ResultType`` variable).
RESULTS_LAST = "VisionSystem.ResultManagement.Results.LastResult"
#: ResultType's mandatory children and their variant types (written with the value).
RESULT_CHILDREN = (("ResultId", ua.VariantType.ExtensionObject),
                   ("IsPartial", ua.VariantType.Boolean),
                   ("ResultState", ua.VariantType.Int32),
                   ("InternalRecipeId", ua.VariantType.ExtensionObject),
                   ("InternalConfigurationId", ua.VariantType.ExtensionObject),
                   ("JobId", ua.VariantType.ExtensionObject),
                   ("CreationTime", ua.VariantType.DateTime))
#: ``Station.LastResult`` figures (issue 24, :mod:`station.line.figures`): defect classes and
#: counts per class, the lens metrology (NaN and False where the result has none).
FIGURE_FIELDS: tuple[tuple[str, Any, ua.VariantType], ...] = (
    ("DefectClasses", [], ua.VariantType.String),
    *((f"{c.capitalize()}Count", 0, ua.VariantType.UInt32) for c in CLASSES),
    ("OpticsMeasured", False, ua.VariantType.Boolean),
    ("OpticsInTolerance", False, ua.VariantType.Boolean),
    *((name, float("nan"), ua.VariantType.Double) for name in (
        "FocalLength_mm", "Power_dpt", "PowerError_pct", "Decenter_mm", "DecenterX_mm",
        "DecenterY_mm", "TiltX_deg", "TiltY_deg", "ResidualRms_mrad")))
#: SystemStateDescriptionDataType's id in the MachineVision nodeset.
_SYSTEM_STATE_DESCRIPTION = 3024

#: (parent path, method, role needed, handler name) of the spec's methods.
_SPEC_METHODS = (
    ("VisionSystem.VisionStateMachine", "Halt", "line", "halt"),
    ("VisionSystem.VisionStateMachine", "Reset", "line", "reset"),
    ("VisionSystem.VisionStateMachine.AutomaticModeStateMachine", "StartSingleJob", "line",
     "start_single_job"),
    ("VisionSystem.VisionStateMachine.AutomaticModeStateMachine", "StartContinuous", "line",
     "start_continuous"),
    ("VisionSystem.VisionStateMachine.AutomaticModeStateMachine", "Stop", "line", "stop"),
    ("VisionSystem.VisionStateMachine.AutomaticModeStateMachine", "Abort", "line", "abort"),
    ("VisionSystem.RecipeManagement", "GetRecipeListFiltered", "operator", "get_recipe_list"),
    ("VisionSystem.RecipeManagement", "PrepareRecipe", "line", "prepare"),
    ("VisionSystem.RecipeManagement", "UnprepareRecipe", "line", "unprepare"),
    ("VisionSystem.ResultManagement", "GetResultById", "operator", "get_result"),
    ("VisionSystem.ResultManagement", "GetResultComponentsById", "operator",
     "get_result_components"),
    ("VisionSystem.ResultManagement", "GetResultListFiltered", "operator", "get_result_list"),
    ("VisionSystem.SafetyStateManagement", "ReportSafetyState", "line", "report_safety"),
)


class AddressSpace:
    """The instance's nodes by string node id, and the variables to write."""

    def __init__(self) -> None:
        self.idx = 0  # the station's namespace
        self.mv = 0  # the MachineVision namespace
        #: node id string → (variable node, its variant type, the last value written)
        self.nodes: dict[str, Any] = {}
        self.server: Server | None = None
        #: State node ids of the spec's state machine types, by state name.
        self.state_ids: dict[str, ua.NodeId] = {}

    def nid(self, path: str) -> ua.NodeId:
        return ua.NodeId(ua.String(path), ua.Int16(self.idx))

    def node(self, path: str) -> Any:
        assert self.server is not None
        return self.server.get_node(self.nid(path))

    async def var(self, parent, path: str, value: Any, vtype: ua.VariantType) -> None:
        name = path.rsplit(".", 1)[-1]
        node = await parent.add_variable(self.nid(path), ua.QualifiedName(name, self.idx),
                                         ua.Variant(value, vtype))
        self.nodes[path] = [node, vtype, value]

    def track(self, path: str, vtype: ua.VariantType) -> None:
        """Write an instantiated (spec) variable through :meth:`set` too."""
        self.nodes[path] = [self.node(path), vtype, object()]

    async def set(self, path: str, value: Any) -> None:
        """Write a variable; a value equal to the last one written is not written again."""
        entry = self.nodes[path]
        if entry[2] == value and type(entry[2]) is type(value):
            return
        await entry[0].write_value(ua.Variant(value, entry[1]))
        entry[2] = value


@dataclass
class VisionSystem:
    """The built instance and the generators of the events it emits."""

    node: Any
    result_events: Any
    condition_events: Any


async def _instantiate(space: AddressSpace, parent: Any, type_root: Any, type_path: tuple,
                       path: str, name: str) -> Any:
    """An instance of a MachineVision type (mandatory children only) at node id ``path``."""
    t = await type_node(type_root, space.mv, *type_path)
    nodes = await instantiate(parent, t, nodeid=space.nid(path),
                              bname=ua.QualifiedName(name, space.mv), instantiate_optional=False)
    return nodes[0]


async def _state_ids(srv: Server, space: AddressSpace) -> None:
    root = srv.nodes.base_object_type
    for type_path, names in (
            (("0:StateMachineType", "0:FiniteStateMachineType", "VisionStateMachineType"),
             ("Preoperational", "Operational", "Halted", "Error")),
            (("0:StateMachineType", "0:FiniteStateMachineType",
              "VisionAutomaticModeStateMachineType"),
             ("Initialized", "Ready", "SingleExecution", "ContinuousExecution"))):
        t = await type_node(root, space.mv, *type_path)
        for n in names:
            space.state_ids[n] = (await t.get_child(f"{space.mv}:{n}")).nodeid


async def _station_view(srv: Server, space: AddressSpace, vs: Any, methods: Methods,
                        mode: str) -> None:
    """The flat ``Station`` object: plain variables a PLC reads without structures."""
    V, S = ua.VariantType, ua.VariantType.String
    st = await vs.add_object(space.nid(STATION[:-1]), ua.QualifiedName("Station", space.idx))
    for name, default, vt in (("StationState", "Preoperational", S), ("AllowedActions", [], S),
                              ("LastTransition", "", S), ("Mode", mode, S),
                              ("Ready", False, V.Boolean), ("Devices", [], S),
                              ("ActiveConditions", [], S), ("ConditionCount", 0, V.UInt32),
                              ("LastMethodError", "", S), ("Recipes", [], S),
                              ("PreparedRecipes", [], S), ("SelectedRecipe", "", S),
                              ("PrepareProgress", "", S)):
        await space.var(st, STATION + name, default, vt)
    last = await st.add_object(space.nid(LAST_RESULT[:-1]),
                               ua.QualifiedName("LastResult", space.idx))
    fields: tuple[tuple[str, Any, ua.VariantType], ...] = (
        ("ResultId", "", S), ("PartId", "", S), ("RecipeId", "", S),
                              ("ResultState", "", S), ("Verdict", "", S),
                              ("DefectCount", 0, V.UInt32), ("Reason", "", S),
                              ("SequenceNumber", 0, V.UInt32),
                              ("Timestamp", datetime.datetime(1970, 1, 1, tzinfo=datetime.UTC),
                               V.DateTime))
    for name, default, vt in fields + FIGURE_FIELDS:
        await space.var(last, LAST_RESULT + name, default, vt)
    arg = ua.Argument(Name="RecipeId", DataType=ua.NodeId(ua.Int32(ua.ObjectIds.String)),
                      ValueRank=-1, ArrayDimensions=[],
                      Description=ua.LocalizedText("recipe id"))
    await st.add_method(space.nid(STATION + "SelectRecipe"),
                        ua.QualifiedName("SelectRecipe", space.idx),
                        methods.guarded("SelectRecipe", "line", methods.select, 1), [arg], [])


async def build(srv: Server, space: AddressSpace, methods: Methods, *, mode: str
                ) -> VisionSystem:
    """Load the nodeset, register the station's namespace, build the instance below Objects."""
    space.server = srv
    space.mv = await load(srv)
    space.idx = await srv.register_namespace(NS_URI)
    mv, objects = space.mv, srv.nodes.base_object_type
    await _state_ids(srv, space)
    vs_type = await type_node(objects, mv, "VisionSystemType")
    vs = (await instantiate(srv.nodes.objects, vs_type, nodeid=space.nid("VisionSystem"),
                            bname=ua.QualifiedName("VisionSystem", space.idx),
                            instantiate_optional=False))[0]
    sm = space.node("VisionSystem.VisionStateMachine")
    sm_path = ("0:StateMachineType", "0:FiniteStateMachineType",
               "VisionAutomaticModeStateMachineType")
    await _instantiate(space, sm, objects, sm_path,
                       "VisionSystem.VisionStateMachine.AutomaticModeStateMachine",
                       "AutomaticModeStateMachine")
    for type_name, name in (("RecipeManagementType", "RecipeManagement"),
                            ("ResultManagementType", "ResultManagement"),
                            ("SafetyStateManagementType", "SafetyStateManagement")):
        await _instantiate(space, vs, objects, (type_name,), f"VisionSystem.{name}", name)
    results = await _instantiate(space, space.node("VisionSystem.ResultManagement"), objects,
                                 ("0:FolderType", "ResultFolderType"),
                                 "VisionSystem.ResultManagement.Results", "Results")
    # The last result as a ResultType variable (its mandatory children written with it).
    result_type = await type_node(srv.get_node(ua.ObjectIds.BaseDataVariableType), mv,
                                  "ResultType")
    await instantiate(results, result_type, nodeid=space.nid(RESULTS_LAST),
                      bname=ua.QualifiedName("LastResult", space.idx),
                      instantiate_optional=False)
    for name, vtype in RESULT_CHILDREN:
        space.track(f"{RESULTS_LAST}.{name}", vtype)
    await vs.add_variable(
        space.nid("VisionSystem.SystemState"), ua.QualifiedName("SystemState", mv),
        ua.Variant(None, ua.VariantType.ExtensionObject),
        datatype=ua.NodeId(ua.Int32(_SYSTEM_STATE_DESCRIPTION), ua.Int16(mv)))
    for path in (RESULTS_LAST, "VisionSystem.SystemState"):
        space.track(path, ua.VariantType.ExtensionObject)
    for p in ("VisionSystem.VisionStateMachine.CurrentState",
              "VisionSystem.VisionStateMachine.AutomaticModeStateMachine.CurrentState"):
        space.track(p, ua.VariantType.LocalizedText)
        space.track(p + ".Id", ua.VariantType.NodeId)
    space.track("VisionSystem.SafetyStateManagement.VisionSafetyTriggered",
                ua.VariantType.Boolean)
    space.track("VisionSystem.SafetyStateManagement.VisionSafetyInformation",
                ua.VariantType.String)
    for parent, name, needed, handler in _SPEC_METHODS:
        node = space.node(f"{parent}.{name}")
        n_in = len(await _input_args(node))
        srv.link_method(node, methods.guarded(name, needed, getattr(methods, handler), n_in))
    await _station_view(srv, space, vs, methods, mode)
    result_event = await type_node(srv.nodes.base_event_type, mv, "ResultReadyEventType")
    condition_type = await srv.create_custom_event_type(
        space.idx, "StationConditionEventType", ua.ObjectIds.BaseEventType,
        [("Code", ua.VariantType.String), ("Device", ua.VariantType.String),
         ("Text", ua.VariantType.String)])
    return VisionSystem(node=vs,
                        result_events=await srv.get_event_generator(result_event, vs.nodeid),
                        condition_events=await srv.get_event_generator(condition_type, vs.nodeid))


async def _input_args(method: Any) -> list[Any]:
    for child in await method.get_children():
        if (await child.read_browse_name()).Name == "InputArguments":
            return list(await child.read_value() or [])
    return []

"""The official OPC 40100-1 (Machine Vision) nodeset, loaded into an asyncua server.

``nodesets/Opc.Ua.MachineVision.NodeSet2.xml`` is the OPC Foundation's file, unchanged
(source, commit and licence: ``nodesets/README.md``). :func:`load` imports it
(``Server.import_xml``) and its structures (``load_data_type_definitions``), after which
``ua.ResultDataType``, ``ua.PartIdDataType`` … exist for both servers and clients.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

from asyncua import ua

__all__ = ["MV_URI", "NODESET", "load", "type_node"]

#: The MachineVision namespace (the nodeset's only one).
MV_URI = "http://opcfoundation.org/UA/MachineVision"


def _nodeset_path() -> Path:
    return Path(str(resources.files("station.line.opcua") / "nodesets"
                    / "Opc.Ua.MachineVision.NodeSet2.xml"))


#: Path of the nodeset XML shipped with the package (setuptools package-data).
NODESET = _nodeset_path()


async def load(server_or_client: Any) -> int:
    """Import the nodeset (a server) or only its data types (a client); the namespace index.

    A server gets the nodes and the structures; a client reads the structures' definitions
    from the server it is connected to (``load_data_type_definitions``).
    """
    if hasattr(server_or_client, "import_xml"):
        await server_or_client.import_xml(str(NODESET))
    await server_or_client.load_data_type_definitions()
    return await server_or_client.get_namespace_index(MV_URI)


async def type_node(root: Any, mv: int, *path: str) -> Any:
    """A type node by its path of MachineVision browse names below ``root`` (a types folder
    node: ``nodes.base_object_type``, ``base_event_type`` …)."""
    names = [p if ":" in p else f"{mv}:{p}" for p in path]
    return await root.get_child(names)


def null_nodeid() -> ua.NodeId:
    return ua.NodeId()

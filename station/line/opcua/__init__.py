"""OPC UA server after OPC 40100-1 (Machine Vision); see ``server.py`` and README "OPC UA"."""

from station.line.opcua.server import APP_URI, NS_URI, OpcUaServer

__all__ = ["APP_URI", "NS_URI", "OpcUaServer"]

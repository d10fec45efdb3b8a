"""Fixtures for the line interfaces: an OPC UA client with security on, PLC helpers."""

from __future__ import annotations

import asyncio
import contextlib
import shutil
import socket
from pathlib import Path

import pytest
from asyncua import Client, ua
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256
from pymodbus.client import AsyncModbusTcpClient

from station.app import create_app
from station.line.opcua import NS_URI
from station.line.opcua.certs import ensure_certificate
from tests.station.conftest import (  # noqa: F401  (fixtures re-exported to tests/line)
    ADMIN,
    FakeScanner,
    client_for,
    fake_method,
    mock_settings,
    sim_settings,
)

CLIENT_URI = "urn:lfinspect:tests:opcua-client"
#: The MachineVision namespace (OPC 40100-1), as a generic client knows it.
MV_URI = "http://opcfoundation.org/UA/MachineVision"


def client_certificate(folder: Path) -> tuple[Path, Path]:
    return ensure_certificate(folder, name="test-client", app_uri=CLIENT_URI,
                              hosts=["localhost", socket.gethostname()], client=True)


def trust(var_dir: Path, cert: Path) -> None:
    """Put a client certificate in the station's OPC UA trust list (what an admin does)."""
    trusted = var_dir / "opcua" / "pki" / "trusted"
    trusted.mkdir(parents=True, exist_ok=True)
    shutil.copy(cert, trusted / cert.name)


@contextlib.asynccontextmanager
async def ua_client(endpoint: str, certs: tuple[Path, Path], *, user: str | None = "plc",
                    password: str | None = None, timeout_s: float = 60):
    cert, key = certs
    # The keep-alive probe answers within watchdog_intervall or the client drops the
    # connection; on a loaded test machine a second is too short behind a type browse.
    client = Client(endpoint, timeout=timeout_s, watchdog_intervall=timeout_s)
    client.application_uri = CLIENT_URI
    await client.set_security(SecurityPolicyBasic256Sha256, str(cert), str(key),
                              mode=ua.MessageSecurityMode.SignAndEncrypt)
    if password is not None:
        client.set_user(user or "")
        client.set_password(password)
    async with client:
        client.ns = await client.get_namespace_index(NS_URI)
        client.mv = await client.get_namespace_index(MV_URI)
        yield client


def node(client, path: str):
    return client.get_node(ua.NodeId(path, client.ns))


async def call(client, path: str, *args):
    obj, _ = path.rsplit(".", 1)
    return await node(client, obj).call_method(ua.NodeId(path, client.ns), *args)


# ---------------------------------------------------------------- PLC (Modbus TCP)
async def read_hr(plc, address: int, count: int, unit: int = 1) -> list[int]:
    rr = await plc.read_holding_registers(address, count=count, device_id=unit)
    assert not rr.isError(), rr
    return list(rr.registers)


async def write_hr(plc, address: int, values: list[int], unit: int = 1) -> None:
    rr = await plc.write_registers(address, values, device_id=unit)
    assert not rr.isError(), rr


async def wait_status(plc, mask: int, want: int, timeout_s: float = 10.0,
                      unit: int = 1) -> list[int]:
    """Poll HR 10.. until ``STATUS & mask == want`` (what a PLC task does); the block."""
    async with asyncio.timeout(timeout_s):
        while True:
            regs = await read_hr(plc, 10, 12, unit)
            if regs[0] & mask == want:
                return regs
            await asyncio.sleep(0.002)


# ---------------------------------------------------------------- a station with both
LINE_TOKEN = "line-token-0123456789abcdef"
OPERATOR_TOKEN = "operator-token-0123456789ab"

LINE_CFG = {"opcua": {"enabled": True, "endpoint": "opc.tcp://127.0.0.1:0"},
            "plc": {"modbus": {"enabled": True, "port": 0, "unit": 1, "heartbeat_s": 0.05}},
            "auth": {"tokens": {LINE_TOKEN: "line", OPERATOR_TOKEN: "operator"}}}


class Events:
    """asyncua subscription handler collecting events and data changes."""

    def __init__(self) -> None:
        self.events: asyncio.Queue = asyncio.Queue()

    def event_notification(self, event) -> None:
        self.events.put_nowait(event)

    def datachange_notification(self, node, val, data) -> None:
        pass

    async def next(self, timeout_s: float = 10.0):
        return await asyncio.wait_for(self.events.get(), timeout_s)


def result_content(event) -> dict:
    """A ResultReadyEventType's ``ResultContent`` (Variants of KeyValuePairs) as a dict."""
    pairs = [v.Value if isinstance(v, ua.Variant) else v for v in event.ResultContent]
    return {kv.Key.Name: kv.Value.Value if isinstance(kv.Value, ua.Variant) else kv.Value
            for kv in pairs}


async def subscribe_results(client, handler: Events, type_name: str = "ResultReadyEventType"):
    ns = client.mv if type_name == "ResultReadyEventType" else client.ns
    etype = await client.nodes.base_event_type.get_child(f"{ns}:{type_name}")
    sub = await client.create_subscription(20, handler)
    await sub.subscribe_events(node(client, "VisionSystem"), etype)
    return sub


@pytest.fixture
def line_station(tmp_path):
    """``async with line_station(settings) as (rest, station, line, certs)``; the client
    certificate is trusted beforehand unless ``trusted=False`` (a fresh install)."""

    @contextlib.asynccontextmanager
    async def make(settings, scanner: FakeScanner | None = None, *, trusted: bool = True,
                   **kw):
        scanner = scanner or FakeScanner()
        devices = {"scanner": scanner} if settings.mode == "hardware" else None
        app = create_app(settings, **({"devices": devices} if devices else {}), **kw)
        async with client_for(app) as rest:
            certs = client_certificate(tmp_path / "client-pki")
            if trusted:
                trust(settings.var_dir, certs[0])
            rest.scanner = scanner
            yield rest, app.state.station, app.state.line, certs

    return make


@contextlib.asynccontextmanager
async def plc_client(line):
    plc = AsyncModbusTcpClient("127.0.0.1", port=line.modbus.port, timeout=5, retries=0)
    await plc.connect()
    assert plc.connected
    try:
        yield plc
    finally:
        plc.close()


async def until(check, timeout_s: float = 10.0, every_s: float = 0.02) -> None:
    """Poll ``await check()`` until true (a client watching a value it cannot wait on)."""
    async with asyncio.timeout(timeout_s):
        while not await check():  # noqa: ASYNC110 (polling a remote value is the point)
            await asyncio.sleep(every_s)

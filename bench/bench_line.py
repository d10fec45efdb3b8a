"""Line interfaces: PLC trigger → DONE latency (Modbus TCP) and OPC UA job → event latency.

A PLC task in Python (pymodbus client on 127.0.0.1, polling the status word
every 2 ms as a PLC's cyclic task would) plays the 4-phase handshake of
``station/line/plc/REGISTERS.md``: write part id, TRIGGER↑, wait DONE, read the
result, TRIGGER↓, wait DONE↓. Latency = TRIGGER write sent → DONE seen.
An asyncua client (Basic256Sha256 Sign&Encrypt) calls StartSingleJob and waits
for the job's ResultReady event. Two stations:

* ``instant``: a method that acquires a 16×16 image from an in-memory device and
  processes nothing: the cost of the interface + job queue + store alone.
* ``sim psd``: the simulator's smallest real inspection — a 12 mm lens, 48×48
  points × 5×5 PSD means over Modbus from the PSD simulator, taught k·σ per
  pixel; every third part carries a 0.4 mm bubble (NOK), renders cached.

100 cycles each (quick and full alike).
"""

from __future__ import annotations

import asyncio
import socket
import tempfile
import time
from pathlib import Path
from typing import ClassVar

import numpy as np
import yaml

from bench._station import wait_ready

TOKEN = "bench-admin-token-0123456789"
CYCLES = 100
LENS = {"name": "lens-small-ok",
        "object": {"kind": "lens", "diameter_mm": 12.0, "center_thickness_mm": 3.0,
                   "front_radius_mm": 30.0, "back_radius_mm": -30.0, "ior": 1.5},
        "variation": {"shift_sigma_mm": 0.03, "radius_rel_sigma": 0.002}}
BUBBLE = {**LENS, "name": "lens-small-bubble",
          "defects": [{"kind": "bubble", "center_mm": [1.5, -1.0, 0.0], "radius_mm": 0.4}]}


class _Device:
    connected = True

    async def connect(self, timeout_s: float = 5.0) -> None:
        self.connected = True

    async def stop(self, success: bool = True) -> None:
        pass

    async def close(self) -> None:
        self.connected = False


class _Instant:
    name: ClassVar[str] = "bench-instant"
    devices: ClassVar[tuple[str, ...]] = ("scanner",)
    needs_teach: ClassVar[bool] = False
    nok = False

    async def teach(self, ctx, recipe, progress):
        return {}

    async def acquire(self, ctx, recipe):
        from station.inspection.methods import Acquisition

        img = np.zeros((16, 16), np.float32)
        if _Instant.nok:
            img[4:6, 4:6] = 5.0
        x = np.arange(16) * 0.5
        return Acquisition({"image": img}, x, x.copy(), timings_s={"acquisition": 0.0})

    def process(self, acq, taught, recipe):
        from station.inspection.methods import Processed

        img = acq.data["image"]
        return Processed(img, acq.x_mm, acq.y_mm, np.ones(img.shape, bool))


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values) * 1000, q))


async def _plc_cycles(port: int, place) -> tuple[list[float], int]:
    from pymodbus.client import AsyncModbusTcpClient

    from station.line.plc import HR, Control, Status

    plc = AsyncModbusTcpClient("127.0.0.1", port=port, timeout=30, retries=0)
    await plc.connect()
    lat, wrong = [], 0

    async def status() -> int:
        return (await plc.read_holding_registers(HR.STATUS, count=1, device_id=1)).registers[0]

    try:
        await plc.write_registers(HR.RECIPE_NO, [1, 0, 0], device_id=1)
        for i in range(1, CYCLES + 1):
            nok = i % 3 == 0
            await place(nok)
            await plc.write_registers(HR.PART_ID_HI, [0, i], device_id=1)
            t0 = time.perf_counter()
            await plc.write_registers(HR.CONTROL, [Control.TRIGGER], device_id=1)
            while not (s := await status()) & Status.DONE:  # noqa: ASYNC110 (a PLC polls)
                await asyncio.sleep(0.002)
            lat.append(time.perf_counter() - t0)
            wrong += int(bool(s & Status.NOK) != nok or not s & (Status.OK | Status.NOK))
            await plc.write_registers(HR.CONTROL, [0], device_id=1)
            while await status() & Status.DONE:  # noqa: ASYNC110
                await asyncio.sleep(0.002)
    finally:
        plc.close()
    return lat, wrong


async def _opcua_cycles(line, var_dir: Path, place) -> tuple[list[float], int]:
    from asyncua import Client, ua
    from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

    from station.line.opcua import NS_URI
    from station.line.opcua.certs import ensure_certificate

    uri = "urn:lfinspect:bench:opcua-client"
    cert, key = ensure_certificate(var_dir / "bench-client", name="bench", app_uri=uri,
                                   hosts=["localhost", socket.gethostname()], client=True)
    trusted = var_dir / "opcua" / "pki" / "trusted"
    trusted.mkdir(parents=True, exist_ok=True)
    (trusted / "bench.der").write_bytes(cert.read_bytes())
    client = Client(line.opcua.endpoint, timeout=30)
    client.application_uri = uri
    await client.set_security(SecurityPolicyBasic256Sha256, str(cert), str(key),
                              mode=ua.MessageSecurityMode.SignAndEncrypt)
    client.set_user("bench")
    client.set_password(TOKEN)
    events: asyncio.Queue = asyncio.Queue()

    class Handler:
        def event_notification(self, event):
            events.put_nowait((time.perf_counter(), event))

    lat, wrong = [], 0
    async with client:
        ns = await client.get_namespace_index(NS_URI)
        etype = await client.nodes.base_event_type.get_child(f"{ns}:ResultReadyEventType")
        sub = await client.create_subscription(0, Handler())
        vs = client.get_node(ua.NodeId("VisionSystem", ns))
        await sub.subscribe_events(vs, etype)
        sm = client.get_node(ua.NodeId("VisionSystem.VisionStateMachine", ns))
        start = ua.NodeId("VisionSystem.VisionStateMachine.StartSingleJob", ns)
        for i in range(1, CYCLES + 1):
            nok = i % 3 == 0
            await place(nok)
            t0 = time.perf_counter()
            job = await sm.call_method(start, "", f"ua-{i}", "")
            while True:
                t1, ev = await asyncio.wait_for(events.get(), 60)
                if ev.ResultId == job:
                    break
            lat.append(t1 - t0)
            wrong += int((ev.Verdict == "NOK") != nok)
    return lat, wrong


async def _station(kind: str) -> list[tuple]:
    import httpx

    from station.app import create_app
    from station.inspection.methods import base
    from station.settings import load_settings

    tmp = Path(tempfile.mkdtemp(prefix=f"bench-line-{kind}-"))
    recipes, scenes = tmp / "recipes", tmp / "scenes"
    recipes.mkdir()
    scenes.mkdir()
    line_cfg = {"opcua": {"enabled": True, "endpoint": "opc.tcp://127.0.0.1:0"},
                "plc": {"modbus": {"enabled": True, "port": 0}}}
    kw: dict = {}
    if kind == "instant":
        base.register(_Instant)
        rid = "instant"
        recipe = {"id": rid, "method": _Instant.name, "masks": {"object_only": False},
                  "threshold": {"strategy": "fixed", "value": 1.0}, "tolerance": "1/1×0.5"}
        settings_kw = {"mode": "hardware"}
        kw["devices"] = {"scanner": _Device()}
    else:
        rid = "psd-small"
        for s in (LENS, BUBBLE):
            (scenes / f"{s['name']}.yaml").write_text(yaml.safe_dump(s))
        recipe = {"id": rid, "method": "psd", "tolerance": "1/2×0.25",
                  "acquisition": {"spatial": [48, 48], "angular": [5, 5], "field_mm": [16, 16],
                                  "timeout_s": 30},
                  "threshold": {"strategy": "sigma", "k": 6, "per_pixel": True, "floor": 0.02},
                  "masks": {"edge_margin_mm": 1.0},
                  "teach": {"parts": [f"lens-small-ok#{k}" for k in range(1, 5)]}}
        settings_kw = {"mode": "simulator", "scenes_dir": scenes,
                       "simulator": {"scene": "lens-small-ok", "devices": ["scanner", "psd"]}}
    (recipes / f"{rid}.yaml").write_text(yaml.safe_dump(recipe))
    settings = load_settings(tmp / "none.yaml", var_dir=tmp / "var", recipes_dir=recipes,
                             admin_token=TOKEN, warm_kernels=kind != "instant",
                             **settings_kw, **line_cfg)
    app = create_app(settings, **kw)
    rows = []
    async with app.router.lifespan_context(app):
        station, line = app.state.station, app.state.line
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app),
                                     base_url="http://station", timeout=600,
                                     headers={"Authorization": f"Bearer {TOKEN}"}) as c:
            await wait_ready(c)
            (await c.post(f"/api/v1/recipes/{rid}/prepare", params={"wait": "true"})
             ).raise_for_status()

            async def place(nok: bool) -> None:
                if kind == "instant":
                    _Instant.nok = nok
                else:
                    station.bench.place_part(BUBBLE if nok else "lens-small-ok#7")

            await place(False)
            await station.submit({"part_id": "warm-up", "recipe_id": rid},
                                 idempotency_key=None, who="bench")  # first-use costs
            await station.wait_idle(600)
            await place(True)
            await station.submit({"part_id": "warm-up-nok", "recipe_id": rid},
                                 idempotency_key=None, who="bench")
            await station.wait_idle(600)
            plc, plc_wrong = await _plc_cycles(line.modbus.port, place)
            ua_lat, ua_wrong = await _opcua_cycles(line, settings.var_dir, place)
            totals = station.metrics.cycle.get("total", [])[-2 * CYCLES:]
    label = "instant (interface only)" if kind == "instant" else "sim psd 48×48×5×5"
    rows.append((label, "Modbus TRIGGER→DONE", _pct(plc, 50), _pct(plc, 99), max(plc) * 1000,
                 plc_wrong))
    rows.append((label, "OPC UA StartSingleJob→ResultReady", _pct(ua_lat, 50), _pct(ua_lat, 99),
                 max(ua_lat) * 1000, ua_wrong))
    rows.append((label, "station trigger→stored (same jobs)", _pct(totals, 50),
                 _pct(totals, 99), max(totals) * 1000, 0))
    return rows


def run(quick: bool = True) -> str:
    rows = []
    for kind in ("instant", "sim"):
        rows += asyncio.run(_station(kind))
    out = [f"{CYCLES} cycles per row (every third part NOK); latencies in ms",
           "", "| station | path | p50 ms | p99 ms | max ms | wrong verdicts |",
           "|---|---|---:|---:|---:|---:|"]
    out += [f"| {a} | {b} | {c:.1f} | {d:.1f} | {e:.1f} | {f} |" for a, b, c, d, e, f in rows]
    return "\n".join(out)

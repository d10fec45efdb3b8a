"""Interoperability: node-opcua's client (an independent OPC UA stack) against the station.

Needs ``node`` and the npm package ``node-opcua-client`` (``npm install
node-opcua-client@2`` in a folder named by ``NODE_OPCUA_DIR``, default
``/tmp/plc_nodeua``); skipped with the reason when they are not there. It also
walks the trust workflow an integrator follows: the first connection is refused
and its certificate lands in ``var/opcua/pki/rejected/``; moved to
``trusted/``, the second connection works.
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
from pathlib import Path

import pytest

from tests.line.conftest import LINE_CFG, LINE_TOKEN

SCRIPT = Path(__file__).parent / "interop" / "node_opcua_check.js"
NODE_DIR = Path(os.environ.get("NODE_OPCUA_DIR", "/tmp/plc_nodeua"))


def _have_node_opcua() -> bool:
    return bool(shutil.which("node")) and (
        NODE_DIR / "node_modules" / "node-opcua-client" / "package.json").is_file()


async def _run(endpoint: str, home: Path) -> tuple[int, dict]:
    env = {**os.environ, "NODE_PATH": str(NODE_DIR / "node_modules"), "HOME": str(home),
           "XDG_CONFIG_HOME": str(home / ".config")}
    proc = await asyncio.create_subprocess_exec(
        "node", str(SCRIPT), endpoint, "interop", LINE_TOKEN, "fake", env=env,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    out, err = await asyncio.wait_for(proc.communicate(), 90)
    lines = [ln for ln in out.decode().splitlines() if ln.startswith("{")]
    assert lines, (out.decode()[-2000:], err.decode()[-2000:])
    return proc.returncode, json.loads(lines[-1])


@pytest.mark.skipif(not _have_node_opcua(), reason=f"node or node-opcua-client not found "
                    f"(npm install node-opcua-client@2 in {NODE_DIR})")
async def test_node_opcua_client(mock_settings, line_station, tmp_path):
    async with line_station(mock_settings(**LINE_CFG), trusted=False) as (rest, station, line, _):
        await rest.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        pki = station.settings.var_dir / "opcua" / "pki"
        code, first = await _run(line.opcua.endpoint, tmp_path)
        assert code != 0 and not first["ok"], first
        rejected = list((pki / "rejected").glob("*.der"))
        assert len(rejected) == 1, first
        shutil.move(rejected[0], pki / "trusted" / rejected[0].name)  # the admin's step
        code, second = await _run(line.opcua.endpoint, tmp_path)
        assert code == 0 and second["ok"], second
        assert {"VisionStateMachine", "RecipeManagement", "ResultManagement"} <= set(
            second["children"])
        assert second["stationState"] == "Ready" and second["start"] == "Good"
        assert second["event"]["partId"] == "node-part-1" and second["event"]["verdict"] == "OK"
        r = (await rest.get(f"/api/v1/results/{second['jobId']}")).json()
        assert r["part_id"] == "node-part-1" and r["content"]["verdict"] == "OK"

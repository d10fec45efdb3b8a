"""Who gets into the OPC UA server, and for how long (issues 25 and 27).

A real asyncua client over Basic256Sha256 Sign&Encrypt: the first contact with an empty
trust store (refused, certificate in ``rejected/``, trusted by moving it, then in); an API
token revoked while its session is open (refused on the next call, the session closed,
audited); wrong passwords counted per client certificate; connection limits.
"""

from __future__ import annotations

import asyncio
import logging
import shutil
import socket

import pytest
from asyncua import ua
from asyncua.ua.uaerrors import BadUserAccessDenied, UaStatusCodeError

from station.line.opcua.certs import ensure_certificate
from tests.line.conftest import (
    ADMIN,
    CLIENT_URI,
    LINE_CFG,
    LINE_TOKEN,
    call,
    node,
    trust,
    ua_client,
    until,
)

REFUSED = (UaStatusCodeError, OSError, TimeoutError, asyncio.TimeoutError, ConnectionError)
STATE = "VisionSystem.Station.StationState"
SELECT = "VisionSystem.Station.SelectRecipe"


async def test_first_contact_with_an_empty_trust_store(mock_settings, line_station):
    """A fresh install: nothing trusted. The client is refused (not BadInternalError), its
    certificate is written to rejected/, and once moved to trusted/ it connects."""
    settings = mock_settings(**LINE_CFG)
    async with line_station(settings, trusted=False) as (_, _, line, certs):
        pki = settings.var_dir / "opcua" / "pki"
        assert not any((pki / "trusted").glob("*"))
        with pytest.raises(REFUSED) as err:
            async with ua_client(line.opcua.endpoint, certs, password=LINE_TOKEN,
                                 timeout_s=10):
                pass
        if isinstance(err.value, UaStatusCodeError):
            assert err.value.code != ua.StatusCodes.BadInternalError
        rejected = list((pki / "rejected").glob("*.der"))
        assert len(rejected) == 1
        shutil.move(rejected[0], pki / "trusted" / rejected[0].name)  # the admin's step
        async with ua_client(line.opcua.endpoint, certs, password=LINE_TOKEN) as ua_c:
            assert await node(ua_c, STATE).read_value() == "Initialized"


async def _token(rest, role: str, label: str) -> tuple[str, str]:
    r = await rest.post("/api/v1/tokens", json={"role": role, "label": label})
    assert r.status_code == 201, r.text
    items = (await rest.get("/api/v1/tokens")).json()["items"]
    (tid,) = [t["id"] for t in items if t.get("label") == label]
    return r.json()["token"], tid


async def test_revoked_token_is_refused_on_the_next_call_and_closed(mock_settings,
                                                                    line_station):
    async with line_station(mock_settings(**LINE_CFG)) as (rest, _, line, certs):
        await rest.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        token, tid = await _token(rest, "line", "hmi-1")
        async with ua_client(line.opcua.endpoint, certs, password=token) as ua_c:
            await call(ua_c, SELECT, "fake")  # allowed while the token lives
            assert len(line.opcua.sessions()) == 1
            assert (await rest.delete(f"/api/v1/tokens/{tid}")).status_code == 200
            with pytest.raises((BadUserAccessDenied, *REFUSED)):
                await call(ua_c, SELECT, "fake")
                await call(ua_c, SELECT, "fake")  # at the latest once the session is gone

            async def closed():
                return line.opcua.sessions() == []

            await until(closed)
        audit = (await rest.get("/api/v1/audit", params={"target": tid})).json()["items"]
        assert "opcua.session.close" in [a["action"] for a in audit]
        # A new session with the revoked token is refused at activation.
        with pytest.raises(REFUSED):
            async with ua_client(line.opcua.endpoint, certs, password=token, timeout_s=10):
                pass


async def test_open_session_of_a_revoked_token_is_closed_without_a_call(mock_settings,
                                                                       line_station):
    async with line_station(mock_settings(**LINE_CFG)) as (rest, _, line, certs):
        token, tid = await _token(rest, "operator", "dash")
        async with ua_client(line.opcua.endpoint, certs, password=token):
            assert len(line.opcua.sessions()) == 1
            await rest.delete(f"/api/v1/tokens/{tid}")

            async def closed():
                return line.opcua.sessions() == []

            await until(closed)  # the housekeeping's check, no call needed


async def test_wrong_passwords_lock_out_only_their_client(mock_settings, line_station,
                                                          tmp_path):
    cfg = {**LINE_CFG, "auth": {**LINE_CFG["auth"], "max_failures": 3}}
    settings = mock_settings(**cfg)
    async with line_station(settings) as (_, _, line, certs):
        # Its own subject: asyncua's trust store matches issuers by subject name.
        hmi = ensure_certificate(tmp_path / "stale-hmi", name="stale-hmi", app_uri=CLIENT_URI,
                                 hosts=["localhost", socket.gethostname()], client=True)
        trust(settings.var_dir, hmi[0])
        ep = line.opcua.endpoint
        for _ in range(4):  # a misconfigured HMI retrying a stale token
            with pytest.raises(REFUSED):
                async with ua_client(ep, hmi, password="stale-token-0000", timeout_s=10):
                    pass
        # That client is over its limit now, even with a good token ...
        with pytest.raises(REFUSED):
            async with ua_client(ep, hmi, password=ADMIN, timeout_s=10):
                pass
        # ... while every other client still gets in.
        async with ua_client(ep, certs, password=ADMIN) as ua_c:
            assert await node(ua_c, STATE).read_value() == "Initialized"


async def test_idle_connections_cannot_lock_out_clients(mock_settings, line_station, caplog):
    cfg = {**LINE_CFG, "opcua": {**LINE_CFG["opcua"], "max_connections": 4,
                                 "handshake_timeout_s": 60}}
    async with line_station(mock_settings(**cfg)) as (_, _, line, certs):
        port = line.opcua.port
        idle = [await asyncio.open_connection("127.0.0.1", port) for _ in range(4)]
        caplog.set_level(logging.WARNING, logger="station.line.opcua")
        # The table is full of connections that never said Hello: a real client still
        # gets in, the oldest idle one is closed for it (logged).
        async with ua_client(line.opcua.endpoint, certs, password=LINE_TOKEN) as ua_c:
            assert await node(ua_c, STATE).read_value() == "Initialized"
            reader, _ = idle[0]
            assert await asyncio.wait_for(reader.read(), 30) == b""  # closed by the server
            assert "no session yet" in caplog.text
        for _, writer in idle:
            writer.close()


async def test_connection_without_a_session_is_closed_after_the_handshake_timeout(
        mock_settings, line_station):
    cfg = {**LINE_CFG, "opcua": {**LINE_CFG["opcua"], "handshake_timeout_s": 0.5}}
    async with line_station(mock_settings(**cfg)) as (_, _, line, _):
        reader, writer = await asyncio.open_connection("127.0.0.1", line.opcua.port)
        assert await asyncio.wait_for(reader.read(), 30) == b""
        writer.close()

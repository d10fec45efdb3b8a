"""Webhook endpoints registered by an admin at run time (issue 25 item 8): URLs checked
(no loopback or link-local target unless configured), deliveries start at once, the
endpoint survives a restart, and it can be removed."""

from __future__ import annotations

import json

import httpx
import pytest

from station.line import webhook_targets
from tests.station.conftest import mock_station, wait_result
from tests.station.test_api_mock import prepare, submit

MES = "http://10.20.0.5:8080/hooks/inspection"
SECRET = "whsec_MDEyMzQ1Njc4OWFiY2RlZg=="


@pytest.fixture
def fake_dns(monkeypatch):
    names = {"mes.line.example": ["10.20.0.5"], "sneaky.example": ["127.0.0.2"],
             "meta.example": ["169.254.169.254"], "v6.example": ["fe80::1"]}

    def resolve(host: str, port: int) -> list[str]:
        if host not in names:
            raise OSError(-2, "Name or service not known")
        return names[host]

    monkeypatch.setattr(webhook_targets, "_resolve", resolve)


@pytest.mark.parametrize("url, why", [
    ("http://127.0.0.1:9000/hook", "loopback"),
    ("http://[::1]/hook", "loopback"),
    ("http://localhost:8000/api/v1/system/halt", "loopback"),
    ("http://169.254.169.254/latest/meta-data", "link-local"),
    ("http://[::ffff:127.0.0.1]/hook", "loopback"),
    ("http://0.0.0.0/hook", "loopback"),
    ("http://sneaky.example/hook", "127.0.0.2"),
    ("http://meta.example/hook", "169.254.169.254"),
    ("http://v6.example/hook", "fe80::1"),
    ("http://nowhere.example/hook", "does not resolve"),
    ("ftp://mes.line.example/hook", "http"),
    ("not a url", "valid URL"),
])
async def test_refused_targets_are_422_and_register_nothing(mock_settings, fake_dns, url, why):
    async with mock_station(mock_settings()) as c:
        n = len(c.station.webhooks)
        r = await c.post("/api/v1/webhooks/endpoints", json={"url": url, "secret": SECRET})
        assert r.status_code == 422, r.text
        assert why in r.json()["error"]["message"]
        assert len(c.station.webhooks) == n
        assert (await c.get("/api/v1/webhooks/endpoints")).json()["items"] == []


async def test_local_targets_when_configured(mock_settings, fake_dns):
    async with mock_station(mock_settings(webhook_local_targets=True)) as c:
        r = await c.post("/api/v1/webhooks/endpoints",
                         json={"url": "http://127.0.0.1:9000/hook", "secret": SECRET})
        assert r.status_code == 201, r.text


async def test_register_deliver_restart_remove(mock_settings, fake_dns):
    got: list[tuple[str, dict]] = []

    def handler(request: httpx.Request) -> httpx.Response:
        got.append((str(request.url), json.loads(request.content)))
        return httpx.Response(204)

    settings = mock_settings()
    transport = httpx.MockTransport(handler)
    async with mock_station(settings, http_transport=transport) as c:
        await prepare(c)
        r = await c.post("/api/v1/webhooks/endpoints",
                         json={"url": MES, "secret": SECRET, "events": ["ResultReady"]})
        assert r.status_code == 201, r.text
        made = r.json()
        assert made["url"] == MES and made["id"].startswith("wh_")
        assert "secret" not in json.dumps(made)
        again = await c.post("/api/v1/webhooks/endpoints", json={"url": MES, "secret": SECRET})
        assert again.status_code == 409
        job = (await wait_result(c, await submit(c, "p1")))["job_id"]
        sender = next(w for w in c.station.webhooks if w.key == MES)
        assert await sender.drain(10)
        summary = (await c.get("/api/v1/webhooks")).json()["items"]
        assert [(s["endpoint"], s["delivered"]) for s in summary] == [(MES, 1)]
        audit = (await c.get("/api/v1/audit")).json()["items"]
        assert audit[0]["action"] == "webhook.create" and audit[0]["target"] == made["id"]
    assert [(u, b["data"]["job_id"]) for u, b in got] == [(MES, job)]
    stored = settings.var_dir / "webhooks.json"
    assert stored.stat().st_mode & 0o077 == 0  # it holds the secret
    async with mock_station(settings, http_transport=transport) as c:  # a restart
        items = (await c.get("/api/v1/webhooks/endpoints")).json()["items"]
        assert [i["id"] for i in items] == [made["id"]]
        assert MES in [w.key for w in c.station.webhooks]
        r = await c.delete(f"/api/v1/webhooks/endpoints/{made['id']}")
        assert r.status_code == 200 and r.json()["url"] == MES
        assert MES not in [w.key for w in c.station.webhooks]
        assert MES not in c.station.store.result_endpoints
        assert (await c.get("/api/v1/webhooks/endpoints")).json()["items"] == []
        r = await c.delete(f"/api/v1/webhooks/endpoints/{made['id']}")
        assert r.status_code == 404
    async with mock_station(settings, http_transport=transport) as c:
        assert MES not in [w.key for w in c.station.webhooks]


async def test_operator_may_not_register(mock_settings, fake_dns):
    async with mock_station(mock_settings(auth={"tokens": {"op-token-0123456789": "operator"}})
                            ) as c:
        r = await c.post("/api/v1/webhooks/endpoints", json={"url": MES, "secret": SECRET},
                         headers={"Authorization": "Bearer op-token-0123456789"})
        assert r.status_code == 403

"""An acknowledgement names the person (the API token's label), not only a token id
(issue 25 item 9); the audit log keeps the role and id."""

from __future__ import annotations

from tests.station.conftest import mock_station, wait_result
from tests.station.test_api_mock import prepare, submit


async def test_acknowledged_by_is_the_token_label(mock_settings):
    async with mock_station(mock_settings()) as c:
        await prepare(c)
        job = (await wait_result(c, await submit(c, "p1")))["job_id"]
        made = (await c.post("/api/v1/tokens", json={"role": "operator",
                                                     "label": "Anna, shift B"})).json()
        anna = {"Authorization": f"Bearer {made['token']}"}
        r = await c.post(f"/api/v1/results/{job}/acknowledge", headers=anna)
        assert r.status_code == 200, r.text
        assert r.json()["acknowledged_by"] == f"Anna, shift B (operator:{made['id']})"
        assert (await c.get(f"/api/v1/results/{job}")).json()["acknowledged_by"] == (
            f"Anna, shift B (operator:{made['id']})")
        audit = (await c.get("/api/v1/audit")).json()["items"]
        assert (audit[0]["action"], audit[0]["who"]) == (
            "result.acknowledge", f"operator:{made['id']}")
        # a token without a label: its role and id, as before
        bare = (await c.post("/api/v1/tokens", json={"role": "operator"})).json()
        r = await c.post(f"/api/v1/results/{job}/acknowledge",
                         headers={"Authorization": f"Bearer {bare['token']}"})
        assert r.json()["acknowledged_by"] == f"operator:{bare['id']}"

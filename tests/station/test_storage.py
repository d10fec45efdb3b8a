"""Issue 27 regressions of the store: a full disk is a condition, a 507 and recovers by
itself; multi-row changes are one transaction.

The full disk is SQLite's own ``SQLITE_FULL`` ("database or disk is full"), made by
capping the database at its current page count (``PRAGMA max_page_count``) — the error a
real full volume gives (``make soak`` fills a real small volume where it may mount one).
"""

from __future__ import annotations

import asyncio
import sqlite3

import pytest

from station.store import space
from tests.station.conftest import mock_station, wait_result

JOB = {"part_id": "p", "recipe_id": "fake"}


async def _cap(store, pages: int | None) -> None:
    def fn(db):
        n = db.execute("PRAGMA page_count").fetchone()[0] if pages is None else pages
        db.execute(f"PRAGMA max_page_count={int(n)}")
    await store.run(fn)


async def test_acknowledge_and_its_audit_row_are_one_transaction(mock_settings):
    async with mock_station(mock_settings()) as c:
        await c.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        job_id = (await c.post("/api/v1/jobs", json=JOB)).json()["job_id"]
        await wait_result(c, job_id)
        # The audit row cannot be written (as on a full disk): nothing may be saved.
        await c.station.store.run(lambda db: db.execute(
            "CREATE TEMP TRIGGER no_audit BEFORE INSERT ON audit"
            " BEGIN SELECT RAISE(ABORT, 'audit refused'); END"))
        with pytest.raises(sqlite3.IntegrityError, match="audit refused"):
            await c.station.results.acknowledge(job_id, "operator:test")
        got = (await c.get(f"/api/v1/results/{job_id}")).json()
        assert got["acknowledged_at"] is None and got["acknowledged_by"] is None, \
            "the acknowledgement was saved without its audit row"
        await c.station.store.run(lambda db: db.execute("DROP TRIGGER no_audit"))
        r = await c.post(f"/api/v1/results/{job_id}/acknowledge")
        assert r.status_code == 200 and r.json()["acknowledged_by"]
        audit = (await c.get("/api/v1/audit", params={"target": job_id})).json()["items"]
        assert [a["action"] for a in audit] == ["result.acknowledge"]


def test_disk_full_errors_are_recognised():
    import errno

    assert space.is_disk_full(sqlite3.OperationalError("database or disk is full"))
    assert space.is_disk_full(OSError(errno.ENOSPC, "No space left on device"))
    assert not space.is_disk_full(sqlite3.OperationalError("database is locked"))
    assert not space.is_disk_full(OSError(errno.EACCES, "denied"))
    err = space.StorageFullError(3.4)
    assert (err.status_code, err.code, err.message) == (507, "storage_full",
                                                         "storage full: 3 MB free")


async def test_a_full_disk_is_a_condition_a_507_and_recovers_by_itself(mock_settings):
    settings = mock_settings(store={"free_space_check_s": 3600, "free_space_warn_mb": 512,
                                    "free_space_resume_mb": 8})
    async with mock_station(settings) as c:
        st = c.station
        free = [10_000.0]
        st.store.free_space = lambda: free[0]
        await c.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        await wait_result(c, (await c.post("/api/v1/jobs", json=JOB)).json()["job_id"])
        assert (await c.get("/api/v1/system")).json()["storage"]["state"] == "ok"

        # Space runs low: a warning before it is full (the state stays Ready).
        free[0] = 100.0
        await st.storage.check()
        sysdoc = (await c.get("/api/v1/system")).json()
        assert sysdoc["storage"] == {"state": "low", "free_mb": 100.0, "warn_mb": 512}
        assert sysdoc["state"] == "Ready"
        assert any(e.type == "StorageLow" for e in st.events.history())

        # Full: the write that fails answers 507 in the error shape, names the free space.
        free[0] = 2.0
        await _cap(st.store, None)
        posted = []
        for _ in range(200):
            r = await c.post("/api/v1/jobs", json=JOB)
            if r.status_code != 202:
                break
            posted.append(r.json()["job_id"])
            # the job ended, or its end could not be stored (polled: no event for either)
            while st.jobs.in_flight and not st.storage.active:  # noqa: ASYNC110
                await asyncio.sleep(0.01)
            if st.storage.active:  # the job's end could not be stored: kept for later
                r = await c.post("/api/v1/jobs", json=JOB)
                break
        assert r.status_code == 507, r.text
        err = r.json()["error"]
        assert err["code"] == "storage_full" and err["device"] == "store"
        assert "storage full: 2 MB free" in err["message"] and "recovers" in err["hint"]
        assert int(r.headers["Retry-After"]) >= 1
        # The station says so: state Error with the condition (the PLC's FAULT bit and
        # OPC UA's state read this state machine), and new work answers 507, not 409.
        sysdoc = (await c.get("/api/v1/system")).json()
        assert sysdoc["state"] == "Error" and sysdoc["storage"]["state"] == "full"
        assert [x["code"] for x in sysdoc["conditions"]] == ["storage_full"]
        again = await c.post("/api/v1/jobs", json=JOB)
        assert again.status_code == 507 and again.json()["error"]["code"] == "storage_full"
        assert any(e.type == "ConditionRaised" and e.data["code"] == "storage_full"
                   for e in st.events.history())

        # Still full: the watch's probe write fails, nothing changes.
        free[0] = 50.0
        await st.storage.check()
        assert st.sm.state.value == "Error"
        # Space is back: the station recovers without an operator.
        await _cap(st.store, 1 << 30)
        await st.storage.check()
        sysdoc = (await c.get("/api/v1/system")).json()
        assert sysdoc["state"] == "Ready" and sysdoc["conditions"] == []
        r = await c.post("/api/v1/jobs", json=JOB)
        assert r.status_code == 202, r.text
        # Nothing was lost: every job accepted before and after has its final result.
        for job_id in [*posted, r.json()["job_id"]]:
            assert (await wait_result(c, job_id))["result_state"] == "Completed"
        assert st.jobs.unsaved == {}
        history = (await c.get("/api/v1/conditions")).json()["items"]
        assert any(h["code"] == "storage_full" and h["cleared_at"] for h in history)

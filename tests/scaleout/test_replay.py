"""station replay: archived parts re-judged with another recipe version, serially and on a
real Dask cluster (separate `dask scheduler` / `dask worker` processes on 127.0.0.1)."""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from station import replay

VENV_BIN = Path(sys.executable).parent


def _rows(var: Path) -> list[tuple]:
    db = sqlite3.connect(var / "station.db")
    try:
        return db.execute("SELECT job_id, result_state, verdict, reason, content FROM results"
                          " ORDER BY seq").fetchall()
    finally:
        db.close()


@pytest.fixture(scope="module")
def serial_v2(archive_var):
    prepared = replay.prepare_replay(archive_var["var"], "replay-cmd@2", archive_var["since"])
    return prepared, replay.run_replay(prepared, serial=True)


def test_replaying_the_same_version_reproduces_every_stored_verdict(archive_var):
    prepared = replay.prepare_replay(archive_var["var"], "replay-cmd@1", archive_var["since"])
    assert len(prepared["parts"]) == 240  # the other recipe's and the early result left out
    rep = replay.run_replay(prepared, serial=True)
    n_ok = archive_var["old"].count("OK")
    assert rep["confusion"] == {"OK": {"OK": n_ok, "NOK": 0, "failed": 0},
                                "NOK": {"OK": 0, "NOK": 240 - n_ok, "failed": 0}}
    assert rep["changed"] == [] and rep["failed"] == []


def test_a_higher_threshold_turns_some_rejects_into_accepts(serial_v2, archive_var):
    _prepared, rep = serial_v2
    c = rep["confusion"]
    assert rep["recipe"]["version"] == 2 and rep["parts"] == 240
    assert c["OK"]["NOK"] == 0 and c["NOK"]["OK"] > 0 and c["NOK"]["NOK"] > 0
    assert sum(c["OK"].values()) == archive_var["old"].count("OK")
    assert len(rep["changed"]) == c["NOK"]["OK"]
    ch = rep["changed"][0]
    assert ch["old"]["verdict"] == "NOK" and ch["new"]["verdict"] == "OK"
    assert ch["old"]["link"] == f"/api/v1/results/{ch['job_id']}"
    assert ch["new"]["link"] == f"/api/v1/replays/{rep['replay_id']}/results/{ch['job_id']}"
    assert rep["results"][ch["job_id"]]["verdict"] == "OK"


@pytest.fixture
def dask_cluster(tmp_path):
    """A scheduler and two single-threaded workers, each its own process (real entry points)."""
    sched_file = tmp_path / "scheduler.json"
    env = {**os.environ, "NUMBA_NUM_THREADS": "1", "PYTHONPATH": str(Path.cwd())}
    procs = [subprocess.Popen(
        [str(VENV_BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
         "--no-dashboard", "--scheduler-file", str(sched_file)],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.is_file() or not sched_file.read_text().strip():
            assert time.monotonic() < deadline, "dask scheduler did not start"
            time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for _ in range(2):
            procs.append(subprocess.Popen(
                [str(VENV_BIN / "dask"), "worker", address, "--host", "127.0.0.1",
                 "--nthreads", "1", "--nworkers", "1", "--no-dashboard"],
                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                start_new_session=True))
        from distributed import Client

        with Client(address, timeout=30) as c:
            c.wait_for_workers(2, timeout=90)
            assert len(c.scheduler_info()["workers"]) == 2
        yield address
    finally:
        for p in reversed(procs):  # only the processes this fixture started
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=10)


def test_replay_on_a_scheduler_and_two_worker_processes_equals_serial(
        dask_cluster, serial_v2, archive_var):
    prepared, serial = serial_v2
    before = _rows(archive_var["var"])
    rep = replay.run_replay(prepared, scheduler=dask_cluster, unit_timeout_s=120)
    assert rep["parts"] >= 200 and rep["failed"] == []
    assert rep["confusion"] == serial["confusion"]
    assert {k: v["verdict"] for k, v in rep["results"].items()} == \
        {k: v["verdict"] for k, v in serial["results"].items()}
    assert [c["job_id"] for c in rep["changed"]] == [c["job_id"] for c in serial["changed"]]
    assert rep["parts_per_s"] > 0
    assert _rows(archive_var["var"]) == before  # nothing in the results store overwritten


def test_a_retired_archive_is_a_recorded_failure(archive_var, tmp_path):
    var = tmp_path / "var"
    shutil.copytree(archive_var["var"], var)
    shutil.rmtree(var / "artifacts" / "job-0005")
    prepared = replay.prepare_replay(var, "replay-cmd", archive_var["since"], "LOT-A-000?")
    assert [p["part_id"] for p in prepared["parts"]] == [f"LOT-A-{k:04d}" for k in range(10)]
    rep = replay.run_replay(prepared, serial=True)
    assert [f["job_id"] for f in rep["failed"]] == ["job-0005"]
    assert "no raw archive" in rep["failed"][0]["why"]
    assert sum(v["failed"] for v in rep["confusion"].values()) == 1


@pytest.mark.parametrize(("ref", "since", "glob", "match"), [
    ("replay-cmd@x", "2026-01-01", None, "ID@VERSION"),
    ("../etc", "2026-01-01", None, "ID@VERSION"),
    ("replay-cmd@9", "2026-01-01", None, "no version 9"),
    ("nope", "2026-01-01", None, "unknown recipe"),
    ("replay-cmd", "yesterday", None, "expected a date"),
    ("replay-cmd", "2026-01-01", "x" * 300, "1..256"),
])
def test_bad_replay_requests_are_refused(archive_var, ref, since, glob, match):
    with pytest.raises(ValueError, match=match):
        replay.prepare_replay(archive_var["var"], ref, since, glob)


def test_station_replay_cli(archive_var, capsys):
    from station.cli import main

    before = _rows(archive_var["var"])
    rc = main(["replay", "--recipe", "replay-cmd@2", "--since", archive_var["since"],
               "--part-id", "LOT-B-*", "--serial", "--var-dir", str(archive_var["var"]), "-q"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert "| old \\ new | OK | NOK | failed |" in out.out and "on 120 archived parts" in out.out
    assert "report in" in out.err
    assert _rows(archive_var["var"]) == before
    rc = main(["replay", "--recipe", "replay-cmd@2", "--since", "nonsense", "--serial",
               "--var-dir", str(archive_var["var"])])
    assert rc == 2 and "expected a date" in capsys.readouterr().err


async def test_replay_api(archive_var, mock_settings, tmp_path):
    from station.app import create_app
    from tests.station.conftest import ADMIN, FakeScanner, client_for

    var = tmp_path / "var"
    shutil.copytree(archive_var["var"], var)
    app = create_app(mock_settings(var_dir=var), devices={"scanner": FakeScanner()})
    async with client_for(app) as c:
        bad = await c.post("/api/v1/replays", json={"recipe": "replay-cmd@77",
                                                    "since": archive_var["since"]})
        assert bad.status_code == 422 and "no version 77" in bad.json()["error"]["message"]
        big = await c.post("/api/v1/replays", json={"recipe": "r", "since": "x" * 65})
        assert big.status_code == 422
        extra = await c.post("/api/v1/replays", json={"recipe": "r", "since": "2026-01-01",
                                                      "scheduler": "tcp://evil:1"})
        assert extra.status_code == 422
        noauth = await c.post("/api/v1/replays", headers={"Authorization": "Bearer nope"},
                              json={"recipe": "replay-cmd", "since": archive_var["since"]})
        assert noauth.status_code == 401
        r = await c.post("/api/v1/replays", json={"recipe": "replay-cmd@2",
                                                  "since": archive_var["since"],
                                                  "part_id": "LOT-A-00*", "serial": True})
        assert r.status_code == 202, r.text
        rid = r.json()["replay_id"]
        assert r.headers["location"] == f"/api/v1/replays/{rid}"
        deadline = time.monotonic() + 60
        while True:
            doc = (await c.get(f"/api/v1/replays/{rid}")).json()
            if doc["state"] != "running":
                break
            assert time.monotonic() < deadline
            await asyncio.sleep(0.05)
        assert doc["state"] == "completed", doc
        assert doc["progress"] == {"done": 100, "total": 100}
        assert "results" not in doc and set(doc["confusion"]) == {"OK", "NOK"}
        for ch in doc["changed"]:
            one = await c.get(ch["new"]["link"])
            assert one.status_code == 200 and one.json()["verdict"] == ch["new"]["verdict"]
        assert (await c.get(f"/api/v1/replays/{rid}/results/none")).status_code == 404
        assert (await c.get("/api/v1/replays/rp-000000000000")).status_code == 404
        assert (await c.get("/api/v1/replays/../x")).status_code == 404
        js = await c.get("/static/replays.js")  # the dashboard's replay panel
        assert js.status_code == 200 and "/api/v1/replays" in js.text
        # loaded by the page's entry module (the dashboard is ES modules)
        assert 'from "./replays.js"' in (await c.get("/static/app.js")).text
        items = (await c.get("/api/v1/replays")).json()["items"]
        assert items[0]["replay_id"] == rid and items[0]["state"] == "completed"
    assert ADMIN

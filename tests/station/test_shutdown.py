"""SIGTERM / SIGINT end the daemon within 10 s even while a large acquisition renders
(issue 14: it took 56 s when the render thread ran on)."""

from __future__ import annotations

import signal
import time

import httpx
import pytest

from station.store import Store
from tests.station import live
from tests.station.conftest import ADMIN
from tests.station.test_cancel import BIG


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_mid_render_stops_the_daemon_within_10_s(tmp_path, sig):
    station = live.start(tmp_path, [BIG])
    try:
        with httpx.Client(base_url=station.url, timeout=30,
                          headers={"Authorization": f"Bearer {ADMIN}"}) as c:
            assert c.post("/api/v1/recipes/cmd-big/prepare",
                          params={"wait": "true"}).status_code == 200
            job_id = c.post("/api/v1/jobs", json={"part_id": "big",
                                                  "recipe_id": "cmd-big"}).json()["job_id"]
            deadline = time.monotonic() + 30
            while c.get(f"/api/v1/results/{job_id}").json().get("stage") != "acquiring":
                assert time.monotonic() < deadline
                time.sleep(0.05)
            time.sleep(1.0)  # well into the render (minutes of tracing if left alone)
            assert c.get("/health").status_code == 200
        t0 = time.monotonic()
        station.proc.send_signal(sig)
        rc = station.proc.wait(timeout=60)
        took = time.monotonic() - t0
    finally:
        station.close()
    assert took < 10, station.text
    # uvicorn re-raises a captured SIGTERM after the clean shutdown (the conventional
    # exit by that signal, which systemd counts as success); SIGINT exits 0.
    assert rc in (0, -signal.SIGTERM), station.text
    assert "Application shutdown complete" in station.text
    assert "Traceback" not in station.text, station.text
    store = Store(tmp_path / "var")
    store.open()
    try:
        res = store.get_result(job_id)
    finally:
        store.close()
    assert res["result_state"] == "Aborted"

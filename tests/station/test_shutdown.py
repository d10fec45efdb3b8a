"""SIGTERM / SIGINT end the daemon within 10 s even while a large acquisition renders
(issue 14: it took 56 s when the render thread ran on)."""

from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time

import httpx
import pytest
import yaml

from station.store import Store
from tests.station.conftest import ADMIN, LENS, write_recipes
from tests.station.test_cancel import BIG


def _start(tmp_path):
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    (scenes / "lens-small-ok.yaml").write_text(yaml.safe_dump(LENS))
    recipes = write_recipes(tmp_path / "recipes", [BIG])
    config = tmp_path / "station.yaml"
    config.write_text(yaml.safe_dump({
        "mode": "simulator", "host": "127.0.0.1", "port": 0, "var_dir": str(tmp_path / "var"),
        "recipes_dir": str(recipes), "scenes_dir": str(scenes), "warm_kernels": False,
        "admin_token": ADMIN,
        "simulator": {"scene": "lens-small-ok", "devices": ["scanner", "psd"]}}))
    env = {k: v for k, v in os.environ.items() if not k.startswith("STATION_")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "station.cli", "serve", "--config", str(config)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    lines: queue.Queue[str] = queue.Queue()
    log: list[str] = []

    def pump():
        for line in proc.stderr:
            log.append(line)
            lines.put(line)

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=1)
        except queue.Empty:
            assert proc.poll() is None, "".join(log)
            continue
        m = re.search(r"running on http://127\.0\.0\.1:(\d+)", line)
        if m:
            return proc, f"http://127.0.0.1:{m.group(1)}", log, reader
    proc.kill()
    raise AssertionError("the station did not start:\n" + "".join(log))


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_mid_render_stops_the_daemon_within_10_s(tmp_path, sig):
    proc, url, log, pump = _start(tmp_path)
    try:
        with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {ADMIN}"},
                          timeout=30) as c:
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
        proc.send_signal(sig)
        rc = proc.wait(timeout=60)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        pump.join(10)
        proc.stderr.close()
    assert took < 10, "".join(log)
    # uvicorn re-raises a captured SIGTERM after the clean shutdown (the conventional
    # exit by that signal, which systemd counts as success); SIGINT exits 0.
    assert rc in (0, -signal.SIGTERM), "".join(log)
    assert "Application shutdown complete" in "".join(log)
    assert "Traceback" not in "".join(log), "".join(log)
    store = Store(tmp_path / "var")
    store.open()
    try:
        res = store.get_result(job_id)
    finally:
        store.close()
    assert res["result_state"] == "Aborted"

"""A station daemon in its own process (``station serve``) on 127.0.0.1, port 0."""

from __future__ import annotations

import os
import queue
import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import yaml

from tests.station.conftest import ADMIN, LENS, write_recipes


class Live:
    """The process, its URL and its log (stderr lines)."""

    def __init__(self, proc: subprocess.Popen, url: str, log: list[str],
                 reader: threading.Thread) -> None:
        self.proc, self.url, self.log, self._reader = proc, url, log, reader

    @property
    def text(self) -> str:
        return "".join(self.log)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(10)
        self.proc.stderr.close()


def start(tmp_path: Path, recipes: list[dict[str, Any]], **settings: Any) -> Live:
    """Start ``station serve`` in simulator mode (scanner + PSD) with ``recipes``."""
    scenes = tmp_path / "scenes"
    scenes.mkdir(exist_ok=True)
    (scenes / "lens-small-ok.yaml").write_text(yaml.safe_dump(LENS))
    folder = write_recipes(tmp_path / "recipes", recipes)
    config = tmp_path / "station.yaml"
    config.write_text(yaml.safe_dump({
        "mode": "simulator", "host": "127.0.0.1", "port": 0, "var_dir": str(tmp_path / "var"),
        "recipes_dir": str(folder), "scenes_dir": str(scenes), "warm_kernels": False,
        "admin_token": ADMIN,
        "simulator": {"scene": "lens-small-ok", "devices": ["scanner", "psd"]}, **settings}))
    env = {k: v for k, v in os.environ.items() if not k.startswith("STATION_")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "station.cli", "serve", "--config", str(config)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    lines: queue.Queue[str] = queue.Queue()
    log: list[str] = []

    def pump() -> None:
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
            if proc.poll() is not None:
                break
            continue
        m = re.search(r"running on http://127\.0\.0\.1:(\d+)", line)
        if m:
            return Live(proc, f"http://127.0.0.1:{m.group(1)}", log, reader)
    live = Live(proc, "", log, reader)
    live.close()
    raise AssertionError("the station did not start:\n" + live.text)

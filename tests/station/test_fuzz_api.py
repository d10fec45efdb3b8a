"""A schema-driven fuzzing campaign (schemathesis) against a live simulator-mode station.

The daemon runs in its own process on 127.0.0.1, port 0; schemathesis reads its
``/openapi.json`` and sends generated requests to every operation (examples, coverage and
fuzzing phases, deterministic generation, a bounded number of examples) with every check enabled: no
server error, every status and body as documented, the ``Allow`` header of 405 answers,
authentication not ignored, invalid data rejected, valid data accepted (see
``schemathesis.toml`` beside this file for the operations whose valid-data answers
include 422 and why). The event stream (SSE, never ends) is left out.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.station import live
from tests.station.conftest import ADMIN, sim_recipe

HERE = Path(__file__).resolve().parent
MAX_EXAMPLES = 5


@pytest.mark.slow
def test_schemathesis_finds_no_failure(tmp_path):
    # The fuzzer sends many bad tokens on purpose (ignored_auth); a high failure limit keeps
    # the auth rate limit (429, declared) from hiding the operations behind it.
    station = live.start(tmp_path, [sim_recipe("cmd-small", "cmd", 0.05)],
                         jobs={"queue_size": 2}, auth={"max_failures": 1_000_000},
                         long_poll_max_s=0.2)  # ?wait=60 on a filter nothing matches
    try:
        run = subprocess.run(
            [sys.executable, "-m", "schemathesis.cli", "--config-file",
             str(HERE / "schemathesis.toml"), "run", f"{station.url}/openapi.json",
             "--checks", "all", "--phases", "examples,coverage,fuzzing",
             "--max-examples", str(MAX_EXAMPLES), "--workers", "1",
             "--generation-deterministic", "--no-shrink", "--request-timeout", "60",
             "--exclude-path", "/api/v1/events", "--no-color",
             "-H", f"Authorization: Bearer {ADMIN}"],
            capture_output=True, text=True, timeout=600, cwd=tmp_path)
    finally:
        station.close()
    out = run.stdout + run.stderr
    assert run.returncode == 0, out[-20000:]
    summary = out[out.rindex("SUMMARY"):]
    assert "Failures:" not in summary and "Errors:" not in summary, summary
    assert "Traceback" not in station.text, station.text[-10000:]

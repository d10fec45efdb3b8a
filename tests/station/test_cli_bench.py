"""``station bench``: ``--help`` works, and a long area is not silent (issue 25 item 9)."""

from __future__ import annotations

import sys
import time
import types

import pytest

import bench.__main__ as runner
from station.cli import main


def test_station_bench_help_lists_areas_and_evaluation_commands(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: station bench")
    assert "pipeline" in out and "--full" in out
    assert "station bench {accuracy,confusion,current,limit,rates,stability} --help" in \
        out.replace("\n", " ")


def test_station_bench_unknown_area_is_an_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "no-such-area"])
    assert exc.value.code == 2
    assert "unknown benchmark area" in capsys.readouterr().err


def test_an_area_says_it_started_and_tables_stay_on_stdout(monkeypatch, capsys):
    fake = types.ModuleType("bench.bench_fake")
    fake.run = lambda quick: f"| table | quick={quick} |"
    monkeypatch.setitem(sys.modules, "bench.bench_fake", fake)
    monkeypatch.setattr(runner, "_areas", lambda: ["fake"])
    monkeypatch.setattr(runner, "_keep_alive", lambda: __import__("threading").Event())
    assert main(["bench", "fake"]) == 0
    out = capsys.readouterr()
    assert "| table | quick=True |" in out.out and "bench:" not in out.out
    assert "(bench: fake in quick mode; each table follows" in out.err


def test_keep_alive_reports_while_an_area_runs(capsys):
    stop = runner._keep_alive(every_s=0.01)
    err = ""
    try:
        for _ in range(500):  # bounded: the beat thread prints within a few ticks
            time.sleep(0.01)
            err += capsys.readouterr().err
            if "still measuring" in err:
                break
    finally:
        stop.set()
    assert "(bench: still measuring, " in err and "s so far)" in err

"""The README is a short user guide (issue 25 item 10): at most 250 lines, a two-command
quick start, the path token → teach → inspect, which device interfaces are standards and
which are this project's own, and no link to a file that is not there."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def test_readme_is_short():
    assert len(README.splitlines()) <= 250


def test_quick_start_is_two_commands_and_names_the_path():
    start = README.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    block = start.split("```sh", 1)[1].split("```", 1)[0]
    assert [ln.split()[:2] for ln in block.strip().splitlines()] == [["make", "run"],
                                                                       ["make", "test"]]
    assert "token → teach → inspect" in README
    assert start.index("**Token.**") < start.index("**Teach.**") < start.index("**Inspect.**")


def test_device_interfaces_say_standard_or_own():
    rows = {r.split("|")[1].strip(): r for r in README.splitlines()
            if r.startswith("| ") and r.count("|") >= 5}
    assert "**standard**" in rows["camera"] and "GenICam" in rows["camera"]
    assert "Modbus TCP or RTU" in rows["PSD"]
    assert "OPC UA" in rows["line / MES"] and "**standard**" in rows["line / MES"]
    for own in ("laser deflection scanner", "light-field generator",
                "dark-field light controller"):
        assert "**this project's own**" in rows[own], own


def test_relative_links_exist():
    missing = [t for t in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", README)
               if not re.match(r"[a-z]+:", t) and not (ROOT / t).exists()]
    assert missing == []

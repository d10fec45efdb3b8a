"""The repository's layout as a contract: no import circles, small station modules, the
third release's packages, and the second release's module paths still importing."""

from __future__ import annotations

import ast
import importlib
import sys
from pathlib import Path

import grimp
import pytest

import station

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("station", "sim", "drivers", "pipeline")
#: The longest a station module may grow before it is split along its seams.
MAX_STATION_LINES = 450
#: Entries at station/'s top level (packages and shared modules).
MAX_STATION_ENTRIES = 20


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = 0
    for root in sorted(edges):
        if root in index:
            continue
        work = [(root, iter(sorted(edges[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(edges.get(w, ())))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def test_cycle_finder_finds_a_circle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_circles() -> None:
    """Every import counts (module level and inside functions), except those for type
    checking only: a circle broken by a late import is still a circle."""
    graph = grimp.build_graph(*PACKAGES, exclude_type_checking_imports=True)
    edges = {m: set(graph.find_modules_directly_imported_by(m)) for m in graph.modules}
    assert _cycles(edges) == []


def test_station_modules_are_small() -> None:
    long = {str(p.relative_to(ROOT)): n for p in (ROOT / "station").rglob("*.py")
            if (n := len(p.read_text().splitlines())) > MAX_STATION_LINES}
    assert long == {}


def test_station_top_level_is_packages_and_a_shared_floor() -> None:
    entries = [p for p in (ROOT / "station").iterdir()
               if not p.name.startswith((".", "__pycache__")) and p.name != "__init__.py"]
    assert len(entries) <= MAX_STATION_ENTRIES, sorted(p.name for p in entries)
    for name in ("inspection", "store", "line", "runtime", "api", "evaluation"):
        assert (ROOT / "station" / name / "__init__.py").is_file(), name
    for p in entries:
        module = p / "__init__.py" if p.is_dir() else p
        if p.name == "static" or module.suffix != ".py":
            continue  # the dashboard's files
        doc = ast.get_docstring(ast.parse(module.read_text()))
        assert doc and doc.strip(), f"{module.relative_to(ROOT)} has no docstring"


@pytest.mark.parametrize(("old", "name"), [
    ("station.recipes", "Recipe"), ("station.store", "Store"), ("station.decide", "decide"),
    ("station.registration", "TeachLot"), ("station.methods", "get_method"),
    ("station.methods.scanner", "CmdMethod"), ("station.opcua", "OpcUaServer"),
    ("station.plc.modbus", "ModbusHandshake"), ("station.store_results", "insert_job"),
    ("station.webhooks", "WebhookSender"), ("station.tolerance", "parse"),
])
def test_second_release_paths_still_import(old: str, name: str) -> None:
    module = importlib.import_module(old)
    new = station.MOVED.get(old) or next(
        (v + old[len(k):] for k, v in station.MOVED.items() if old.startswith(k + ".")), old)
    assert module is sys.modules[new]
    assert hasattr(module, name)
    exec(f"from {old} import {name}", {})  # the statement users write

"""The inspection-station daemon: state machine, recipes, jobs, results, REST API.

Packages: :mod:`station.inspection` (what a part is judged by), :mod:`station.store` (what is
kept), :mod:`station.line` (OPC UA, PLC, webhooks), :mod:`station.runtime` (the running
station's services), :mod:`station.api` (REST), :mod:`station.evaluation` (benches). The
modules at this level are the shared floor: settings, auth, tokens, events, state, errors,
fixtures.

The second release's flat module paths (``station.recipes``, ``station.decide``,
``station.methods``, ``station.opcua``, ``station.store_results``, …) still import: each is an
alias of the module's new home (:data:`MOVED`), resolved on first import, so
``from station.recipes import Recipe`` and ``from station.store import Store`` keep working.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
from types import ModuleType

__all__ = ["MOVED"]

#: Old module path → new module path (the third release's packages). A submodule of an old
#: package (``station.methods.base``) follows its package.
MOVED: dict[str, str] = {
    "station.methods": "station.inspection.methods",
    "station.decide": "station.inspection.decide",
    "station.registration": "station.inspection.registration",
    "station.tolerance": "station.inspection.tolerance",
    "station.recipes": "station.inspection.recipes",
    "station.params": "station.inspection.params",
    "station.budget": "station.inspection.budget",
    "station.store_results": "station.store.results",
    "station.store_schema": "station.store.schema",
    "station.store_sql": "station.store.sql",
    "station.durable": "station.store.durable",
    "station.artifacts": "station.store.artifacts",
    "station.archive": "station.store.archive",
    "station.opcua": "station.line.opcua",
    "station.plc": "station.line.plc",
    "station.lineio": "station.line.lineio",
    "station.webhooks": "station.line.webhooks",
}


def _new_name(fullname: str) -> str | None:
    for old, new in MOVED.items():
        if fullname == old or fullname.startswith(old + "."):
            return new + fullname[len(old):]
    return None


class _AliasLoader(importlib.abc.Loader):
    def __init__(self, target: str) -> None:
        self.target = target

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        # The new module itself, not a copy: one set of globals, one registry of methods.
        return importlib.import_module(self.target)

    def exec_module(self, module: ModuleType) -> None:
        """Nothing to run: the new module ran when it was imported."""


class _MovedFinder(importlib.abc.MetaPathFinder):
    """Resolves an old module path of :data:`MOVED` to the module at its new path."""

    def find_spec(self, fullname: str, path: object = None,
                  target: object = None) -> importlib.machinery.ModuleSpec | None:
        new = _new_name(fullname)
        if new is None:
            return None
        return importlib.machinery.ModuleSpec(fullname, _AliasLoader(new))


if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
    sys.meta_path.insert(0, _MovedFinder())

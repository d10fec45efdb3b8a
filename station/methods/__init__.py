"""Inspection methods, one module per family, registered by name.

Every module in this package is imported here, so adding a method family is
adding one module that decorates its classes with :func:`register`.
"""

from __future__ import annotations

import importlib
import pkgutil

from station.methods.base import (
    Acquisition,
    Method,
    MethodContext,
    Processed,
    Progress,
    get_method,
    method_names,
    method_params,
    register,
)

__all__ = [
    "Acquisition",
    "Method",
    "MethodContext",
    "Processed",
    "Progress",
    "get_method",
    "method_names",
    "method_params",
    "register",
]

for _info in pkgutil.iter_modules(__path__):
    if _info.name != "base" and not _info.name.startswith("_"):
        importlib.import_module(f"{__name__}.{_info.name}")

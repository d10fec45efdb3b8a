"""Inspection methods, one module per family, registered by name.

Every module in this package is imported here, so adding a method family is
adding one module that decorates its classes with :func:`register`.
"""

from __future__ import annotations

import importlib
import pkgutil

from station.methods import base
from station.methods.base import *  # noqa: F403  # the package's names are its base module's

__all__ = base.__all__

for _info in pkgutil.iter_modules(__path__):  # noqa: F405  # the package's own path
    if _info.name != "base" and not _info.name.startswith("_"):
        importlib.import_module(f"{__name__}.{_info.name}")

"""Inspection methods, one module per family, registered by name.

Every module in this package is imported here, so adding a method family is
adding one module that decorates its classes with :func:`register`; the lookups
(:func:`get_method`, :func:`method_names`, :func:`method_params`) live here, after
the imports, so that every method is registered when they answer.
"""

from __future__ import annotations

import importlib
import pkgutil

from station.inspection.methods import base
from station.inspection.methods.base import *  # noqa: F403  # the package's names are its base module's
from station.inspection.methods.base import Method
from station.inspection.params import MethodParams, NoParams

__all__ = [*base.__all__, "get_method", "method_names", "method_params"]

for _info in pkgutil.iter_modules(__path__):  # noqa: F405  # the package's own path
    if _info.name != "base" and not _info.name.startswith("_"):
        importlib.import_module(f"{__name__}.{_info.name}")


def _registered(name: str) -> type:
    try:
        return base._REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown method {name!r}; known methods: {method_names()}") from None


def get_method(name: str) -> Method:
    """A fresh instance of the method registered as ``name``.

    Raises
    ------
    KeyError
        With the known names, when ``name`` is not registered.
    """
    return _registered(name)()


def method_params(name: str) -> type[MethodParams]:
    """The ``Params`` model of the method registered as ``name`` (``NoParams`` if it has none).

    Raises
    ------
    KeyError
        With the known names, when ``name`` is not registered.
    """
    cls = _registered(name)
    params = getattr(cls, "Params", NoParams)
    if not (isinstance(params, type) and issubclass(params, MethodParams)):
        raise TypeError(f"method {name!r}: Params must be a "
                        "station.inspection.params.MethodParams "
                        f"subclass, got {params!r}")
    return params


def method_names() -> list[str]:
    """Registered method names, sorted."""
    return sorted(base._REGISTRY)

"""Query strings of the REST API: unknown parameters are refused, times are epoch or ISO 8601.

- :func:`forbid_unknown_query`: an app-wide dependency; a query parameter that the route
  does not declare answers 422 (``?since=`` on a route without it used to be accepted and
  silently ignored, so a client's filter did nothing and it could not tell).
- :func:`instant`: a ``since``/``until`` value, epoch seconds (``1767225600.5``) or an ISO
  8601 time (``2026-12-25T01:00:00Z``; without an offset it is UTC), as epoch seconds.
"""

from __future__ import annotations

import datetime as dt
import math
from typing import Any

from fastapi import Request
from fastapi.exceptions import RequestValidationError

__all__ = ["forbid_unknown_query", "instant"]

_known: dict[int, frozenset[str]] = {}  # id(route) → its query parameter names


def _query_names(dependant: Any) -> set[str]:
    names = {p.alias for p in dependant.query_params}
    for sub in dependant.dependencies:
        names |= _query_names(sub)
    return names


async def forbid_unknown_query(request: Request) -> None:
    """422 for a query parameter the ``/api/`` route does not declare."""
    if not request.query_params or not request.url.path.startswith("/api/"):
        return
    route = request.scope.get("route")
    dependant = getattr(route, "dependant", None)
    if dependant is None:
        return
    known = _known.get(id(route))
    if known is None:
        known = _known[id(route)] = frozenset(_query_names(dependant))
    unknown = sorted(set(request.query_params) - known)
    if unknown:
        raise RequestValidationError([
            {"loc": ("query", name), "type": "extra_forbidden",
             "msg": "unknown query parameter" + (
                 f" (this route takes {', '.join(sorted(known))})" if known else
                 " (this route takes none)")}
            for name in unknown])


def instant(value: str | None, name: str) -> float | None:
    """``value`` (epoch seconds or ISO 8601) as epoch seconds; 422 naming ``name`` when it is
    neither."""
    if value is None:
        return None
    try:
        t = float(value)
    except ValueError:
        try:
            when = dt.datetime.fromisoformat(value.strip().replace("Z", "+00:00"))
        except ValueError:
            t = math.nan
        else:
            if when.tzinfo is None:
                when = when.replace(tzinfo=dt.UTC)
            t = when.timestamp()
    if not math.isfinite(t) or t < 0:
        raise RequestValidationError([{
            "loc": ("query", name), "type": "value_error",
            "msg": "a time as epoch seconds (1767225600) or ISO 8601 "
                   "(2026-12-25T01:00:00Z)"}])
    return t


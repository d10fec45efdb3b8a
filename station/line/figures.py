"""The numbers of a result's content for the line's flat views (issue 24).

OPC UA ``VisionSystem.Station.LastResult`` and the PLC's holding registers carry plain
numbers, not the content's JSON: per-class defect counts and the lens metrology figures
are derived here once, so both views always show the same figures of the same result.
The classes are the result contract's (``docs/design.md``); a defect without a class (a
result from before classes) counts as ``unknown``.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["CLASSES", "class_counts", "defect_classes", "optics_figures"]

#: The defect classes of the result contract, in the order the flat views list them.
CLASSES = ("bubble", "inclusion", "scratch", "shape", "unknown")


def defect_classes(content: dict[str, Any]) -> list[str]:
    """Each defect's class, in the result's order (``unknown`` where it has none)."""
    out = []
    for d in content.get("defects") or []:
        cls = d.get("class") if isinstance(d, dict) else None
        out.append(cls if cls in CLASSES else "unknown")
    return out


def class_counts(content: dict[str, Any]) -> dict[str, int]:
    """``{class: number of defects}`` for every class of :data:`CLASSES`."""
    counts = dict.fromkeys(CLASSES, 0)
    for cls in defect_classes(content):
        counts[cls] += 1
    return counts


def _num(v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return math.nan
    return f if math.isfinite(f) else math.nan


def optics_figures(content: dict[str, Any]) -> dict[str, Any]:
    """The lens figures of a result: ``measured``, ``focal_mm``, ``power_dpt``,
    ``power_error_pct`` (against the nominal; NaN without one), ``decenter_mm`` (its
    length), ``decenter_x_mm``, ``decenter_y_mm``, ``tilt_x_deg``, ``tilt_y_deg``,
    ``residual_rms_mrad`` and ``in_tolerance`` — NaN (False) for a result without optics."""
    o = content.get("optics") or {}
    dec = list(o.get("decenter_mm") or [math.nan, math.nan])[:2]
    tilt = list(o.get("tilt_deg") or [math.nan, math.nan])[:2]
    dx, dy = _num(dec[0]), _num(dec[1])
    return {"measured": bool(o), "focal_mm": _num(o.get("focal_mm")),
            "power_dpt": _num(o.get("power_dpt")),
            "power_error_pct": _num(o.get("power_error_pct")),
            "decenter_mm": math.hypot(dx, dy), "decenter_x_mm": dx, "decenter_y_mm": dy,
            "tilt_x_deg": _num(tilt[0]), "tilt_y_deg": _num(tilt[1]),
            "residual_rms_mrad": _num(o.get("residual_rms_mrad")),
            "in_tolerance": bool(o) and o.get("ok") is not False}

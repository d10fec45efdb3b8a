"""ISO 10110 tolerances for localised imperfections: parse the notation, judge defects.

Notation (ISO 10110-3 bubbles and inclusions, ISO 10110-7 surface imperfections):

* ``1/N×A`` — at most ``N`` bubbles/inclusions of grade number ``A`` (mm);
* ``5/N×A`` — at most ``N`` localised surface imperfections of grade ``A``;
* ``LN'×A'`` — at most ``N'`` long scratches (longer than 2 mm) of width ``A'``,
  written after a ``5/`` code with ``;`` (``5/3×0.16;L2×0.01``) or on its own.

The grade number of a defect is the square root of its projected area (mm), so
``N×A`` allows a total area of ``N·A²``. As the standard allows, smaller defects
may replace the allowed ones as long as their summed area stays within
``N·A²``; a single defect with a grade above ``A`` is never allowed. Defects
with a grade below ``min_grade_fraction·A`` are not counted (the standard's
"negligible" imperfections; 0 counts everything).

Design choice: a defect with a ``class`` (:mod:`station.inspection.lens`) is graded by the
part of the standard that covers it — a ``bubble`` or an ``inclusion`` by the ``1/`` codes
(ISO 10110-3), a ``scratch`` or a ``shape`` defect (a surface imperfection) by the ``5/``
and ``L`` codes (ISO 10110-7) — where the recipe has codes of that part, else by the
codes it has (a tolerance of one part only judges every defect, as before classes). An
``unknown`` or unclassed defect is judged by every localised code; elongated defects longer
than 2 mm are judged by the ``L`` code when the recipe has one (they are long scratches).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Literal

__all__ = ["LONG_SCRATCH_MIN_LENGTH_MM", "Tolerance", "ToleranceCode", "evaluate", "parse"]

#: ISO 10110-7: a scratch longer than this is a "long scratch" with its own code.
LONG_SCRATCH_MIN_LENGTH_MM = 2.0

_TIMES = r"\s*[x×X*]\s*"
_NUM = r"(\d+(?:\.\d+)?)"
_LOCAL = re.compile(rf"^\s*([15])\s*/\s*(\d+){_TIMES}{_NUM}\s*$")
_LONG = re.compile(rf"^\s*L\s*(\d+){_TIMES}{_NUM}\s*$")


@dataclass(frozen=True)
class ToleranceCode:
    """One parsed code: ``kind`` is ``"inclusions"`` (1/), ``"surface"`` (5/) or ``"long"`` (L)."""

    kind: Literal["inclusions", "surface", "long"]
    count: int
    grade_mm: float
    text: str

    @property
    def total_area_mm2(self) -> float:
        return self.count * self.grade_mm**2


@dataclass(frozen=True)
class Tolerance:
    codes: tuple[ToleranceCode, ...]
    min_grade_fraction: float = 0.0

    @property
    def text(self) -> str:
        return "; ".join(c.text for c in self.codes)


def parse(notation: str | list[str], *, min_grade_fraction: float = 0.0) -> Tolerance:
    """Parse ISO 10110 notation, e.g. ``"1/3×0.16"`` or ``["5/2×0.1;L1×0.01"]``.

    Raises
    ------
    ValueError
        Naming the part that is not a ``1/N×A``, ``5/N×A`` or ``LN×A`` code.
    """
    parts: list[str] = []
    for item in [notation] if isinstance(notation, str) else list(notation):
        if not isinstance(item, str):
            raise ValueError(f"tolerance code must be a string, got {item!r}")
        parts += [p for p in item.split(";") if p.strip()]
    if not parts:
        raise ValueError("tolerance is empty; give at least one ISO 10110 code such as '1/3×0.16'")
    if not 0.0 <= min_grade_fraction < 1.0:
        raise ValueError(f"min_grade_fraction must be in [0, 1), got {min_grade_fraction}")
    codes = []
    for part in parts:
        if m := _LOCAL.match(part):
            kind: Literal["inclusions", "surface", "long"] = (
                "inclusions" if m.group(1) == "1" else "surface"
            )
            count, grade = int(m.group(2)), float(m.group(3))
            text = f"{m.group(1)}/{count}×{m.group(3)}"
        elif m := _LONG.match(part):
            kind, count, grade = "long", int(m.group(1)), float(m.group(2))
            text = f"L{count}×{m.group(2)}"
        else:
            raise ValueError(
                f"tolerance code {part.strip()!r} is not ISO 10110 notation; expected '1/N×A' "
                "(bubbles, inclusions), '5/N×A' (surface imperfections) or 'LN×A' (long scratches)"
            )
        if grade <= 0:
            raise ValueError(f"grade number in {part.strip()!r} must be > 0 mm")
        codes.append(ToleranceCode(kind, count, grade, text))
    return Tolerance(tuple(codes), min_grade_fraction)


@dataclass
class CodeResult:
    code: str
    ok: bool
    counted: int
    area_mm2: float
    allowed_area_mm2: float
    reason: str | None = None
    defects: list[int] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "code": self.code,
            "ok": self.ok,
            "counted": self.counted,
            "area_mm2": round(self.area_mm2, 6),
            "allowed_area_mm2": round(self.allowed_area_mm2, 6),
            "reason": self.reason,
            "defects": self.defects,
        }


def evaluate(
    tol: Tolerance, defects: list[dict[str, Any]]
) -> tuple[bool, str | None, list[CodeResult]]:
    """Judge ``defects`` (dicts with ``area_mm2``, ``grade_mm``, ``length_mm``, ``width_mm``).

    Returns
    -------
    ok : bool
    reason : str or None
        The first violated rule in words, ``None`` when ``ok``.
    results : list of CodeResult
        One entry per code, for the result record.
    """
    has_long = any(c.kind == "long" for c in tol.codes)
    kinds = {c.kind for c in tol.codes}
    part3 = "inclusions" in kinds
    part7 = bool(kinds & {"surface", "long"})
    graded = [_graded_by(d.get("class"), part3, part7) for d in defects]
    is_long = [
        has_long and g != "inclusions" and float(d.get("length_mm", 0.0))
        > LONG_SCRATCH_MIN_LENGTH_MM for d, g in zip(defects, graded, strict=True)
    ]
    results: list[CodeResult] = []
    for code in tol.codes:
        if code.kind == "long":
            idx = [i for i, long in enumerate(is_long) if long]
            widths = [float(defects[i].get("width_mm", 0.0)) for i in idx]
            r = CodeResult(code.text, True, len(idx), 0.0, 0.0, defects=idx)
            wide = [(w, i) for w, i in zip(widths, idx, strict=True) if w > code.grade_mm]
            if wide:
                w, i = max(wide)
                r.ok, r.reason = False, (
                    f"long scratch #{i + 1} is {w:.3f} mm wide, above {code.grade_mm} mm "
                    f"({_iso(code)})"
                )
            elif len(idx) > code.count:
                r.ok, r.reason = False, (
                    f"{len(idx)} long scratches, at most {code.count} allowed ({code.text})"
                )
            results.append(r)
            continue
        floor = tol.min_grade_fraction * code.grade_mm
        idx = [
            i for i, d in enumerate(defects)
            if not is_long[i] and float(d["grade_mm"]) >= floor
            and graded[i] in ("all", code.kind)
        ]
        area = math.fsum(float(defects[i]["area_mm2"]) for i in idx)
        r = CodeResult(code.text, True, len(idx), area, code.total_area_mm2, defects=idx)
        too_big = [(float(defects[i]["grade_mm"]), i) for i in idx]
        too_big = [(g, i) for g, i in too_big if g > code.grade_mm]
        if too_big:
            g, i = max(too_big)
            r.ok, r.reason = False, (
                f"defect #{i + 1}{_what(defects[i])} has grade {g:.3f} mm, above "
                f"{code.grade_mm} mm ({_iso(code)})"
            )
        elif area > code.total_area_mm2 * (1 + 1e-9):
            r.ok, r.reason = False, (
                f"{len(idx)} defects with {area:.4f} mm² in total exceed the "
                f"{code.total_area_mm2:.4f} mm² that {code.text} allows"
            )
        results.append(r)
    failed = [r for r in results if not r.ok]
    return (not failed, failed[0].reason if failed else None, results)


def _graded_by(cls: Any, part3: bool, part7: bool) -> str:
    """Which codes grade a defect of class ``cls``: ``"inclusions"`` (ISO 10110-3),
    ``"surface"`` (ISO 10110-7: the ``5/`` and ``L`` codes) or ``"all"``."""
    if cls in ("bubble", "inclusion") and part3:
        return "inclusions"
    if cls in ("scratch", "shape") and part7:
        return "surface"
    return "all"


def _what(d: dict[str, Any]) -> str:
    cls = d.get("class")
    return f" ({cls})" if cls and cls != "unknown" else ""


def _iso(code: ToleranceCode) -> str:
    part = "ISO 10110-3" if code.kind == "inclusions" else "ISO 10110-7"
    return f"{part} {code.text}"

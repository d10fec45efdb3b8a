"""Tables and charts of the detection-limit sweep (:mod:`station.evaluation.detection_limit`):
the best recipe per method, every recipe per method family, what was found at each
radius, and detection limit against cycle time per family."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

__all__ = ["best_per_method", "chart", "charts", "markdown"]

_GROUPS = {"scanner": "scanner family (laser deflection scanner)",
           "camera": "camera family (telecentric camera)",
           "placement": "scanner family, taught variation model: nominal pose against the "
                        "line's placement (±2 mm, ±5°)"}

def _mm(v: float | None) -> str:
    return "–" if v is None else f"{v:g}"


def _group(u: dict[str, Any]) -> str:
    # Results written before the camera family joined have no group: scanner units.
    return str(u.get("group", "scanner"))


def _series(u: dict[str, Any]) -> str:
    """A chart line: the variant, or the variant and its pose (placement group)."""
    return str(u.get("series") or u["variant"])


def _knob(u: dict[str, Any]) -> str:
    return str(u.get("knob") or f"{u['spatial'][0]}²")


def best_per_method(res: dict[str, Any]) -> list[dict[str, Any]]:
    """Per family and method the recipe with the smallest limits (bubble, then absorber;
    a tie goes to the shorter cycle): the summary table's rows."""
    rows: dict[tuple[str, str], dict[str, Any]] = {}
    inf = float("inf")
    for u in res["units"]:
        key = (_group(u), _series(u))
        rank = (*(u["limit_mm"].get(k) or inf for k in u["kinds"]), u["cycle_s"])
        if key not in rows or rank < rows[key]["_rank"]:
            rows[key] = {**u, "_rank": rank}
    order = {g: i for i, g in enumerate(_GROUPS)}
    return sorted((dict(r) for r in rows.values()),
                  key=lambda r: (order.get(_group(r), 9), r["_rank"]))


def markdown(res: dict[str, Any]) -> str:
    """The tables: the best recipe per method, then one row per variant and knob value
    (per family), then what was found at each radius."""
    units = res["units"]
    kinds = list(dict.fromkeys(k for u in units for k in u["kinds"]))
    lim = " | ".join(f"limit {k} [mm]" for k in kinds)
    lines = [f"Rule: {res['rule']}. – : no radius found, or the lot had false rejects.", "",
             "**Best recipe per method** (smallest limits; ties: the shorter cycle):", "",
             f"| family | method | recipe | lot parts | false rejects | {lim} | cycle [s] |",
             "|---|---|---|---:|---:|" + "---:|" * len(kinds) + "---:|"]
    for u in best_per_method(res):
        lines.append(f"| {_group(u)} | {u['variant']} | {_knob(u)} | {u['lot_parts']} | "
                     f"{u['false_reject_rate']:.0%} | "
                     + " | ".join(_mm(u["limit_mm"].get(k)) for k in kinds)
                     + f" | {u['cycle_s']:.3f} |")
    for group in _GROUPS:
        rows = [u for u in units if _group(u) == group]
        if not rows:
            continue
        lines += ["", f"**{_GROUPS[group].capitalize()}**, every recipe:", "",
                  f"| method | recipe | lot parts | false rejects | {lim} | images | "
                  "acquisition [s] | processing CPU [ms] | processing wall, best [ms] | "
                  "cycle [s] |",
                  "|---|---|---:|---:|" + "---:|" * len(kinds) + "---:|---:|---:|---:|---:|"]
        for u in rows:
            images = u.get("images", u.get("spatial", [1, 1])[0] * u.get("spatial", [1, 1])[1])
            lines.append(
                f"| {u['variant']} | {_knob(u)} | {u['lot_parts']} | "
                f"{u['false_reject_rate']:.0%} | "
                + " | ".join(_mm(u["limit_mm"].get(k)) for k in kinds)
                + f" | {images} | {u['acquisition_s']:.3f} | {1e3 * u['processing_s']:.1f} | "
                  f"{1e3 * u.get('processing_wall_s', math.nan):.1f} | {u['cycle_s']:.3f} |")
    if units:
        radii = units[0]["radii_mm"]
        lines += ["", "Found per radius (✓ found, · missed):", "",
                  "| method | recipe | " + " | ".join(f"{k} {r:g}" for k in kinds for r in radii)
                  + " |", "|---|---|" + "---:|" * (len(kinds) * len(radii))]
        for u in units:
            cells = ["✓" if u["found"][k][f"{r:g}"] else "·" for k in kinds for r in radii]
            lines.append(f"| {u['variant']} | {_knob(u)} | " + " | ".join(cells) + " |")
    for f in res.get("failed", []):
        lines.append(f"\nFailed unit {f['variant']} {f['knob']}: {f['why']}")
    return "\n".join(lines) + "\n"


def charts(res: dict[str, Any], folder: Path, *, stem: str = "detection_limit",
           dpi: int = 100) -> list[Path]:
    """One chart per method family present in ``res``: ``{stem}_{family}.png``."""
    folder.mkdir(parents=True, exist_ok=True)
    return [chart(res, folder / f"{stem}_{g}.png", group=g, dpi=dpi)
            for g in _GROUPS if any(_group(u) == g for u in res["units"])]


def chart(res: dict[str, Any], path: Path, *, group: str | None = None,
          dpi: int = 100) -> Path:
    """Detection limit against cycle time for one method family (default: every unit),
    one panel per defect kind, one line per method (its points: the knob's values)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    units = [u for u in res["units"] if group is None or _group(u) == group]
    kinds = list(dict.fromkeys(k for u in units for k in u["kinds"]))
    radii = sorted({r for u in units for r in u["radii_mm"]})
    fig, axes = plt.subplots(1, max(len(kinds), 1), figsize=(6.2 * max(len(kinds), 1), 4.2),
                             squeeze=False)
    for ax, kind in zip(axes[0], kinds, strict=False):
        for i, label in enumerate(dict.fromkeys(_series(u) for u in units)):
            pts = sorted((u["cycle_s"], u["limit_mm"][kind], _knob(u))
                         for u in units if _series(u) == label)
            xs = [p[0] for p in pts if p[1] is not None]
            ys = [p[1] for p in pts if p[1] is not None]
            ax.plot(xs, ys, marker="osD^v<>"[i % 7], label=label, color=f"C{i}")
            for p in pts:
                if p[1] is not None:
                    ax.annotate(p[2], (p[0], p[1]), fontsize=7, xytext=(3, 3),
                                textcoords="offset points")
                else:  # no limit: mark at the top, as "not reached"
                    ax.plot([p[0]], [max(radii) * 1.15], marker="x", color=f"C{i}",
                            linestyle="none")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_yticks(radii)
        ax.set_yticklabels([f"{r:g}" for r in radii])
        ax.minorticks_off()
        ax.set_xlabel("cycle time: modelled acquisition + processing [s] (log)")
        ax.set_ylabel("smallest radius found [mm]")
        ax.set_title(f"{kind}: 100 % recall, 0 false rejects", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    lots = sorted({u["lot_parts"] for u in units})
    what = _GROUPS.get(group or "", "every method")
    fig.suptitle(f"Detection limit against cycle time — {what}; lot of "
                 f"{'/'.join(map(str, lots))} good parts (labels: recipe; ×: no limit)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path

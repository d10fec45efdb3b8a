"""Detection limit against cycle time: the smallest defect each recipe finds, and what the
recipe costs.

For each method variant and each setting of the knob (the scanner's spatial sampling),
one *work unit* teaches the variant on the family's good parts, runs a lot of defect-free
parts (false rejects) and then one part per defect kind and radius (a single defect of
that kind at a fixed place). The **detection limit** of a kind is the smallest radius
from which on every larger radius is found, provided the lot has no false reject (a
recipe that rejects good parts has no detection limit: it is not usable). The **cycle
time** of the recipe is its acquisition time plus the measured processing time (CPU
time of ``process``, best of three: least disturbed by other load); the scanner's
acquisition is modelled as one exposure per sample (``lines × points × exposure_us``;
the line flyback is left out), the processing is measured on this machine.

Design choice: a work unit is a plain function of JSON-ready arguments returning a
JSON-ready dict (:func:`run_unit`), so the sweep can be spread over a cluster (the
scale-out engine) unchanged; :func:`run_detection_limit` runs the units one after the
other here. :func:`plan` gives the reduced sweep for a shared 2-core machine or the full
one (more radii and knob values, 24 lot parts).
"""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from station.evaluation.acquire import DIRECT_METHODS, Acquirer
from station.evaluation.runner import Progress, VariantRunner, _quiet
from station.evaluation.suite import Suite, load_suite

__all__ = ["chart", "markdown", "plan", "run_detection_limit", "run_unit", "summarise"]

#: The defect's place on the lens (mm, x y z): off the axis, away from the rim.
_CENTER_MM = (-3.0, 2.5, 0.0)


def plan(suite: Suite, *, full: bool = False, family: str = "lens",
         variants: tuple[str, ...] = ("CMD", "CMD k·σ per pixel", "CMD 3×3", "EMD",
                                      "EMD k·σ per pixel", "PSD")) -> list[dict[str, Any]]:
    """The work units of the sweep (JSON-ready dicts), one per variant and knob value.

    The suite's thresholds (taught maximum, and the registered variation model of the
    k·σ variants). Reduced (default): spatial sampling 48² and 64², radii 0.4–0.05 mm,
    bubble and opaque absorber, 8 lot parts. Full: sampling 48², 64², 96², radii 0.5–0.05 mm in
    six steps, 24 lot parts.
    """
    labels = {v.label for v in suite.variants}
    unknown = [v for v in variants if v not in labels]
    if unknown:
        raise ValueError(f"variants {unknown} are not in suite {suite.name!r}")
    if family not in {f.name for f in suite.families}:
        raise ValueError(f"family {family!r} is not in suite {suite.name!r}")
    spatial = (48, 64, 96) if full else (48, 64)
    radii = (0.5, 0.4, 0.3, 0.2, 0.1, 0.05) if full else (0.4, 0.2, 0.1, 0.05)
    lot = 24 if full else 8
    return [{"suite": suite.name, "family": family, "variant": v, "spatial": [n, n],
             "kinds": ["bubble", "absorber"], "radii_mm": list(radii), "lot_parts": lot,
             "center_mm": list(_CENTER_MM)}
            for v in variants for n in spatial]


async def _run_unit_async(suite: Suite, unit: dict[str, Any], progress: Progress,
                          ) -> dict[str, Any]:
    family = next(f for f in suite.families if f.name == unit["family"])
    base = next(v for v in suite.variants if v.label == unit["variant"])
    if base.method not in DIRECT_METHODS:
        raise ValueError(f"variant {base.label!r} ({base.method}) is acquired through the "
                         "devices; the detection-limit sweep runs direct acquisitions only")
    variant = base.model_copy(update={
        "acquisition": {**base.acquisition, "spatial": list(unit["spatial"])}})
    runner = VariantRunner(suite, family, variant, Acquirer(suite.noise))
    tag = f"{variant.label} {unit['spatial'][0]}²"
    await runner.teach(lambda text: progress(f"{tag} · {text}"))
    good = family.good_scene()
    lot = []
    for i in range(int(unit["lot_parts"])):
        progress(f"{tag} · lot part {i + 1}/{unit['lot_parts']}")
        lot.append(await runner.run_part(good.instance(family.teach_parts + i), "limit-lot",
                                         family.teach_parts + i))
    false_rejects = float(np.mean([p.verdict == "NOK" for p in lot])) if lot else 0.0
    found: dict[str, dict[str, bool]] = {}
    cnr: dict[str, dict[str, float | None]] = {}
    for kind in unit["kinds"]:
        found[kind], cnr[kind] = {}, {}
        for r in unit["radii_mm"]:
            progress(f"{tag} · {kind} r = {r} mm")
            scene = good.with_updates(name=f"{good.name}-{kind}-{r:g}", variation={},
                                      defects=[{"kind": kind, "name": f"{kind}-{r:g}",
                                                "center_mm": list(unit["center_mm"]),
                                                "radius_mm": float(r)}])
            out = await runner.run_part(scene, f"limit-{kind}-{r:g}", 0)
            d = out.defects[0] if out.defects else {"found": False, "cnr": None}
            found[kind][f"{r:g}"] = bool(d["found"])
            cnr[kind][f"{r:g}"] = d["cnr"]
    m, n = unit["spatial"]
    exposure_us = float(runner.recipe.acquisition.get("exposure_us", 10.0))
    acquisition_s = m * n * exposure_us * 1e-6
    # Processing: the CPU time of the method's ``process`` on one good part (best of
    # three; all threads of this process), which other load on a shared machine inflates
    # far less than wall time. The lot's best wall time is kept beside it.
    acq, _ = await runner.acquire(good.instance(family.teach_parts), "limit-lot",
                                  family.teach_parts)
    cpu = []
    for _ in range(3):
        c0 = time.process_time()
        runner.process(acq)
        cpu.append(time.process_time() - c0)
    processing_s = float(min(cpu))
    wall_s = float(np.min([p.process_s for p in lot])) if lot else math.nan
    return {**unit, "method": variant.method, "false_reject_rate": false_rejects,
            "lot_reasons": sorted({p.reason for p in lot if p.reason})[:3],
            "found": found, "cnr": cnr, "acquisition_s": acquisition_s,
            "processing_s": processing_s, "processing_wall_s": wall_s,
            "cycle_s": acquisition_s + processing_s,
            "limit_mm": {k: _limit(found[k], unit["radii_mm"], false_rejects)
                         for k in unit["kinds"]}}


def _limit(found: dict[str, bool], radii: list[float], false_rejects: float) -> float | None:
    """Smallest radius from which every larger one is found; None when the lot has false
    rejects or the largest radius is missed."""
    if false_rejects > 0:
        return None
    best = None
    for r in sorted(radii, reverse=True):
        if not found[f"{r:g}"]:
            break
        best = r
    return best


def run_unit(unit: dict[str, Any], progress: Progress = _quiet) -> dict[str, Any]:
    """One work unit (see :func:`plan`), blocking; JSON-ready in and out."""
    suite = load_suite(unit["suite"])
    return asyncio.run(_run_unit_async(suite, unit, progress))


def run_detection_limit(suite_name: str = "quick", *, full: bool = False,
                        progress: Progress = _quiet) -> dict[str, Any]:
    """Every unit of :func:`plan`, one after the other; see :func:`summarise`."""
    suite = load_suite(suite_name)
    t0 = time.perf_counter()
    results = [run_unit(u, progress) for u in plan(suite, full=full)]
    return summarise(results, wall_s=time.perf_counter() - t0)


def summarise(results: list[dict[str, Any]], *, wall_s: float | None = None) -> dict[str, Any]:
    """The units' results with the noise of the run; the input of :func:`markdown`."""
    return {"units": results, "wall_s": wall_s,
            "rule": "detection limit = smallest radius from which every larger radius is "
                    "found, with no false reject on the lot; cycle = modelled scan "
                    "(one exposure per sample) + measured processing (CPU time, best of 3)"}


def _mm(v: float | None) -> str:
    return "–" if v is None else f"{v:g}"


def markdown(res: dict[str, Any]) -> str:
    """The table: one row per variant and sampling."""
    units = res["units"]
    kinds = list(dict.fromkeys(k for u in units for k in u["kinds"]))
    lines = [f"Rule: {res['rule']}. – : no radius found, or the lot had false rejects.", "",
             "| method | sampling | lot parts | false rejects | "
             + " | ".join(f"limit {k} [mm]" for k in kinds)
             + " | scan [s] | processing CPU [ms] | processing wall, best [ms] | cycle [s] |",
             "|---|---:|---:|---:|" + "---:|" * len(kinds) + "---:|---:|---:|---:|"]
    for u in units:
        lines.append(
            f"| {u['variant']} | {u['spatial'][0]}×{u['spatial'][1]} | {u['lot_parts']} | "
            f"{u['false_reject_rate']:.0%} | "
            + " | ".join(_mm(u["limit_mm"].get(k)) for k in kinds)
            + f" | {u['acquisition_s']:.3f} | {1e3 * u['processing_s']:.1f} | "
              f"{1e3 * u.get('processing_wall_s', math.nan):.1f} | {u['cycle_s']:.3f} |")
    lines += ["", "Found per radius (✓ found, · missed):", "",
              "| method | sampling | " + " | ".join(
                  f"{k} {r:g}" for k in kinds for r in units[0]["radii_mm"]) + " |",
              "|---|---:|" + "---:|" * (len(kinds) * len(units[0]["radii_mm"]))] if units else []
    for u in units:
        cells = ["✓" if u["found"][k][f"{r:g}"] else "·" for k in kinds for r in u["radii_mm"]]
        lines.append(f"| {u['variant']} | {u['spatial'][0]}² | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def chart(res: dict[str, Any], path: Path, *, dpi: int = 100) -> Path:
    """Detection limit against cycle time, one panel per defect kind, one line per method
    (its points: the knob's values)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    units = res["units"]
    kinds = list(dict.fromkeys(k for u in units for k in u["kinds"]))
    fig, axes = plt.subplots(1, max(len(kinds), 1), figsize=(6.2 * max(len(kinds), 1), 4.2),
                             squeeze=False)
    for ax, kind in zip(axes[0], kinds, strict=False):
        for i, label in enumerate(dict.fromkeys(u["variant"] for u in units)):
            pts = sorted((u["cycle_s"], u["limit_mm"][kind], u["spatial"][0])
                         for u in units if u["variant"] == label)
            xs = [p[0] for p in pts if p[1] is not None]
            ys = [p[1] for p in pts if p[1] is not None]
            ax.plot(xs, ys, marker="osD^v"[i % 5], label=label, color=f"C{i}")
            for p in pts:
                if p[1] is not None:
                    ax.annotate(f"{p[2]}²", (p[0], p[1]), fontsize=7, xytext=(3, 3),
                                textcoords="offset points")
                else:  # no limit: mark at the top, as "not reached"
                    ax.plot([p[0]], [max(units[0]["radii_mm"]) * 1.15], marker="x",
                            color=f"C{i}", linestyle="none")
        ax.set_xscale("log")
        ax.set_yscale("log")
        radii = sorted({r for u in units for r in u["radii_mm"]})
        ax.set_yticks(radii)
        ax.set_yticklabels([f"{r:g}" for r in radii])
        ax.minorticks_off()
        ax.set_xlabel("cycle time: modelled scan + processing [s] (log)")
        ax.set_ylabel("smallest radius found [mm]")
        ax.set_title(f"{kind}: 100 % recall, 0 false rejects")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Detection limit against cycle time (labels: sampling; ×: no limit)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path

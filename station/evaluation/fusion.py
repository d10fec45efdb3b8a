"""Evaluation of the dark-field fusion station against thesis 6.3.4 (CNR tables 6.3.4.1-3).

Runs, through the station's own teach → acquire → process → decide path and the
simulated camera and light controller over their wires, the four methods of the
thesis's tables on the three test objects of ``config/scenes/fusion-test-*.yaml``:

=============================  ============================================
thesis                         ours
=============================  ============================================
Bright field                   ``brightfield`` (area light behind the part)
All channel dark field         ``darkfield`` (all 20 sources at once)
Noise-based selective fusion   ``fusion-noise`` (recipe lens-fusion-noise)
SNR-based weighted fusion      ``fusion-snr`` (recipe lens-fusion-snr)
=============================  ============================================

Each thesis region is played by one ground-truth defect (``REGIONS``); the CNR is
Eq. 6.19 of the method's score image over the defect against its own background
ring within the method's inspectable pixels (``pipeline.metrics.cnr_of_defects``),
as ``station inspect`` reports it. Orderings are counted per region as agreeing
method pairs (same sign of the CNR difference as in the thesis).

The good-part lot gives the false-reject rate; the stability sweep moves the part
(x shift after teaching) and drifts the sources' intensities (seeded, per channel)
and reports where each method starts rejecting good parts or losing defects.

Design choice: one bench, one teach per method, every part through the drivers;
renders are cached, so a rerun costs the acquisitions only.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from station.evaluation.thesis import order_agreement

__all__ = ["FUSION_TABLES", "REGIONS", "fusion_bench", "fusion_markdown", "run_fusion_accuracy",
           "run_fusion_stability", "stability_markdown"]

#: (thesis method, our method, recipe id); the bright-field recipe is built here
METHODS = (
    ("Bright field", "brightfield", None),
    ("All channel dark field", "darkfield", "lens-darkfield"),
    ("Noise-based selective fusion", "fusion-noise", "lens-fusion-noise"),
    ("SNR-based weighted fusion", "fusion-snr", "lens-fusion-snr"),
)


@dataclass(frozen=True)
class FusionTable:
    key: str
    scene: str
    regions: tuple[str, ...]
    defects: tuple[str, ...]  # our defect per thesis region
    cnr: dict[str, tuple[float, ...]]  # thesis method -> CNR per region
    role: tuple[str, ...]  # what the region is (from the thesis's text)


FUSION_TABLES: tuple[FusionTable, ...] = (
    FusionTable(
        "6.3.4.1", "fusion-test-1", ("1", "2", "3"),
        ("scratch-1", "scratch-2-weak", "inclusion-3"),
        {"Bright field": (23.45, 10.12, 21.03),
         "All channel dark field": (68.24, 110.59, 120.59),
         "Noise-based selective fusion": (61.33, 96.89, 222.44),
         "SNR-based weighted fusion": (282.50, 215.00, 316.25)},
        ("scratch away from reflections", "weak scratch", "absorbing defect")),
    FusionTable(
        "6.3.4.2", "fusion-test-2", ("1", "2", "3"),
        ("bubble-in-ripples-1", "small-bubble-2", "scratch-in-ripples-3"),
        {"Bright field": (8.91, 14.04, 12.26),
         "All channel dark field": (38.43, 97.38, 1.28),
         "Noise-based selective fusion": (221.78, 118.33, 12.67),
         "SNR-based weighted fusion": (419.67, 165.36, 165.23)},
        ("scattering defect in the ripple zone", "small scattering defect",
         "scattering defect in the ripple zone")),
    FusionTable(
        "6.3.4.3", "fusion-test-3", ("1",), ("small-bubble-1",),
        {"Bright field": (5.16,), "All channel dark field": (29.28,),
         "Noise-based selective fusion": (17.88,), "SNR-based weighted fusion": (171.29,)},
        ("small air bubbles seen in few channels",)),
)

REGIONS = {t.key: dict(zip(t.regions, t.defects, strict=True)) for t in FUSION_TABLES}


def _recipes(recipes_dir=None) -> dict[str, Any]:
    from station.inspection.recipes import Recipe, load_recipe_dir
    from station.settings import REPO_ROOT

    book = load_recipe_dir(recipes_dir or REPO_ROOT / "config" / "recipes")
    out = {m: book[r] for _, m, r in METHODS if r is not None}
    base = out["darkfield"]
    out["brightfield"] = Recipe(
        id="fusion-brightfield", method="brightfield",
        acquisition={"exposure_us": 8000, "pixel_mm": base.acquisition.get("pixel_mm", 0.45),
                     "background_window": 15},
        threshold={"strategy": "fixed", "value": 0.3}, masks=base.masks.model_dump(),
        tolerance=list(base.tolerance), min_area_px=1)
    return out


@asynccontextmanager
async def fusion_bench(*, seed: int = 0, scenes_dir: Any = None) -> AsyncIterator[Any]:
    """The simulated camera and light controller over their wires, the good lens placed
    and the camera primed: yields ``(bench, ctx)`` with the drivers connected, made safe
    and closed on exit."""
    from drivers.base import DeviceSet
    from sim.bench import SimBench
    from station.inspection.methods import MethodContext

    async with SimBench(scenes_dir=scenes_dir, seed=seed, devices=("camera", "light")) as bench:
        bench.place_part("fusion-lens-ok")
        await bench.prime()
        drivers = DeviceSet(bench.make_drivers())
        try:
            await drivers.connect_all(timeout_s=10.0)
            yield bench, MethodContext(devices=drivers, bench=bench)
        finally:
            await drivers.make_safe_all()
            await drivers.close_all()


async def _session(recipes: dict[str, Any], jobs, *, progress, seed: int = 0,
                   scenes_dir=None, drift_sigma: float = 0.0, shift_mm: float = 0.0):
    """Teach every method once, then inspect ``jobs`` = [(label, scene)]; yields rows."""
    from pipeline import metrics
    from station.runtime import run_inspection, teach_recipe

    rows: list[dict[str, Any]] = []
    async with fusion_bench(seed=seed, scenes_dir=scenes_dir) as (bench, ctx):
        for method, recipe in recipes.items():
            async def prog(done: int, total: int, text: str, m: str = method) -> None:
                progress(f"{m}: teach {done}/{total} {text}")

            bench.light_sim.drift[:] = 1.0
            t0 = time.perf_counter()
            taught = await teach_recipe(ctx, recipe, prog)
            teach_s = time.perf_counter() - t0
            rng = np.random.default_rng([seed, 977])
            for label, scene in jobs:
                part = bench.resolve(scene)
                if shift_mm:
                    sx, sy, sz = part.pose.shift_mm
                    part = part.with_updates(pose={"shift_mm": [sx + shift_mm, sy, sz]})
                bench.place_part(part)
                drift = 1.0 + drift_sigma * rng.standard_normal(bench.light_sim.channels)
                bench.light_sim.drift[:] = np.clip(drift, 0.0, None)
                _, processed, decision, t = await run_inspection(ctx, recipe, taught)
                render = bench.last_render
                truths = list(render.truth)
                masks = [tr.mask for tr in truths]
                cnrs = metrics.cnr_of_defects(processed.score, masks,
                                              valid_mask=processed.mask) if masks else []
                match = metrics.match_detections(decision.labels, masks) if masks else None
                rows.append({
                    "method": method, "part": label, "verdict": decision.verdict,
                    "reason": decision.reason, "n_defects": len(decision.defects),
                    "teach_s": round(teach_s, 3),
                    "processing_s": round(t["processing"], 4),
                    "acquisition_s": round(t["acquisition"], 4),
                    "defects": [
                        {"name": tr.name, "kind": tr.kind,
                         "cnr": None if not math.isfinite(c) else round(float(c), 3),
                         "detected": bool(match.detected[i]) if match else False}
                        for i, (tr, c) in enumerate(zip(truths, cnrs, strict=True))],
                })
                progress(f"{method}: {label} {decision.verdict}")
    return rows


def run_fusion_accuracy(*, lot_parts: int = 3, seed: int = 0, progress=lambda text: None,
                        scenes_dir=None, recipes_dir=None) -> dict[str, Any]:
    """The three 6.3.4 tables with ours beside them, and the good lot's false rejects.

    Parameters
    ----------
    lot_parts : int
        Good parts of the lot (``fusion-lens-ok#k`` for k beyond the taught 1..3).
    """
    if not 0 <= lot_parts <= 50:
        raise ValueError(f"lot_parts must be 0..50, got {lot_parts}")
    recipes = _recipes(recipes_dir)
    jobs = [(t.scene, t.scene) for t in FUSION_TABLES]
    jobs += [(f"fusion-lens-ok#{k}", f"fusion-lens-ok#{k}") for k in range(4, 4 + lot_parts)]
    t0 = time.perf_counter()
    rows = asyncio.run(_session(recipes, jobs, progress=progress, seed=seed,
                                scenes_dir=scenes_dir))
    by = {(r["method"], r["part"]): r for r in rows}
    tables = []
    agree_all = pairs_all = 0
    for t in FUSION_TABLES:
        regions = []
        for i, (region, defect) in enumerate(zip(t.regions, t.defects, strict=True)):
            theirs = {m: v[i] for m, v in t.cnr.items()}
            ours: dict[str, float | None] = {}
            for thesis_name, method, _ in METHODS:
                row = by.get((method, t.scene))
                d = next((d for d in row["defects"] if d["name"] == defect), None) if row else None
                ours[thesis_name] = d["cnr"] if d else None
            agree, total = order_agreement(ours, theirs)
            agree_all += agree
            pairs_all += total
            have = {m: v for m, v in ours.items() if v is not None}
            regions.append({"region": region, "defect": defect, "role": t.role[i],
                            "thesis": theirs, "ours": ours, "pairs_agree": agree,
                            "pairs": total, "best_thesis": max(theirs, key=lambda m: theirs[m]),
                            "best_ours": max(have, key=lambda m: have[m]) if have else None})
        tables.append({"key": t.key, "scene": t.scene, "regions": regions})
    lot = {}
    for _, method, _ in METHODS:
        good = [r for r in rows if r["method"] == method and r["part"].startswith("fusion-lens")]
        lot[method] = {"parts": len(good), "false_rejects": sum(r["verdict"] != "OK" for r in good)}
    return {"tables": tables, "rows": rows, "lot": lot, "pairs_agree": agree_all,
            "pairs": pairs_all, "seconds": round(time.perf_counter() - t0, 1)}


def _f(v: float | None) -> str:
    return "–" if v is None else f"{v:.1f}"


def fusion_markdown(res: dict[str, Any]) -> str:
    """The tables side by side (thesis | ours) with the orderings counted."""
    out = []
    for t in res["tables"]:
        out.append(f"**Table {t['key']}** ({t['scene']})\n")
        head = "| method | " + " | ".join(
            f"region {r['region']}: thesis | ours" for r in t["regions"]) + " |"
        out += [head, "|---|" + "---:|---:|" * len(t["regions"])]
        for name, _, _ in METHODS:
            cells = " | ".join(f"{r['thesis'][name]:.2f} | {_f(r['ours'][name])}"
                               for r in t["regions"])
            out.append(f"| {name} | {cells} |")
        out.append("| best (thesis / ours) | " + " | ".join(
            f"{r['best_thesis'].split()[0]} | {(r['best_ours'] or '–').split()[0]}"
            for r in t["regions"]) + " |")
        out.append("| orderings agreeing | " + " | ".join(
            f"{r['pairs_agree']}/{r['pairs']} | " for r in t["regions"]) + "|")
        out.append("")
    out.append(f"Method pairs ordered as in the thesis: **{res['pairs_agree']} of "
               f"{res['pairs']}**.\n")
    out += ["| method | good parts | false rejects |", "|---|---:|---:|"]
    for m, v in res["lot"].items():
        out.append(f"| {m} | {v['parts']} | {v['false_rejects']} |")
    return "\n".join(out) + "\n"


#: The stability sweep: x shift of the part after teaching (mm) and the sources'
#: intensity drift (relative sigma per channel, seeded).
SWEEPS: dict[str, tuple[float, ...]] = {"shift_x_mm": (0.0, 0.1, 0.25, 0.5, 1.0, 1.5, 2.0),
                                        "drift_sigma": (0.0, 0.02, 0.05, 0.1, 0.2)}


def run_fusion_stability(*, lot_parts: int = 2, seed: int = 0, progress=lambda text: None,
                         sweeps: dict[str, tuple[float, ...]] | None = None,
                         methods: tuple[str, ...] = ("darkfield", "fusion-noise", "fusion-snr"),
                         scenes_dir=None, recipes_dir=None) -> dict[str, Any]:
    """False rejects on good parts and defects found on the test objects per sweep value.

    The breakdown point of a method is the first value where a good part is rejected or
    fewer of the test objects' scattering defects are found than at the nominal value.
    """
    if sweeps is None:
        sweeps = SWEEPS
    unknown = set(sweeps) - set(SWEEPS)
    if unknown:
        raise ValueError(f"unknown fusion sweep(s) {sorted(unknown)}; known {sorted(SWEEPS)}")
    recipes = {m: r for m, r in _recipes(recipes_dir).items() if m in methods}
    good = [f"fusion-lens-ok#{k}" for k in range(4, 4 + lot_parts)]
    jobs = [(g, g) for g in good] + [(t.scene, t.scene) for t in FUSION_TABLES]
    out: dict[str, Any] = {"sweeps": []}
    for param, values in sweeps.items():
        points: list[dict[str, Any]] = []
        for value in values:
            kw = {"shift_mm": value} if param == "shift_x_mm" else {"drift_sigma": value}
            rows = asyncio.run(_session(recipes, jobs, progress=progress, seed=seed,
                                        scenes_dir=scenes_dir, **kw))
            for method in recipes:
                mine = [r for r in rows if r["method"] == method]
                fr = sum(r["verdict"] != "OK" for r in mine if r["part"] in good)
                scattering = [d for r in mine if r["part"] not in good for d in r["defects"]
                              if d["kind"] != "absorber"]
                found = sum(d["detected"] for d in scattering)
                points.append({"method": method, "value": value, "false_rejects": fr,
                               "good_parts": len(good), "found": found,
                               "defects": len(scattering)})
            progress(f"stability {param}={value} done")
        breakdown = {}
        for method in recipes:
            pts = [p for p in points if p["method"] == method]
            nominal = pts[0]["found"]
            bad = [p["value"] for p in pts if p["false_rejects"] > 0 or p["found"] < nominal]
            breakdown[method] = bad[0] if bad else None
        out["sweeps"].append({"parameter": param, "points": points, "breakdown": breakdown})
    return out


def stability_markdown(res: dict[str, Any]) -> str:
    out = []
    for s in res["sweeps"]:
        values = sorted({p["value"] for p in s["points"]})
        out += [f"**{s['parameter']}** (false rejects of good parts; scattering defects found)\n",
                "| method | " + " | ".join(f"{v:g}" for v in values) + " | breakdown |",
                "|---|" + "---:|" * (len(values) + 1)]
        for m, b in s["breakdown"].items():
            cells = []
            for v in values:
                p = next(p for p in s["points"] if p["method"] == m and p["value"] == v)
                cells.append(f"{p['false_rejects']}/{p['good_parts']}; "
                             f"{p['found']}/{p['defects']}")
            out.append(f"| {m} | " + " | ".join(cells) + f" | {'–' if b is None else b} |")
        out.append("")
    return "\n".join(out)

"""Error rates measured against the ones teaching states (issue 29): ``station bench rates``.

For each family — a lens type no file of the project holds (drawn here: 25 mm, R 44 / −95 mm,
4.5 mm, n 1.58, sampled 128 × 128 over 32 mm, 24 bubbles and opaque absorbers of 0.1 mm
radius on four rings), the gob and the headlamp of the quick suite with their own defects —
a recipe stating ``threshold.false_reject_rate`` is taught on :data:`TEACH_PARTS` good parts
of its lot and judges ``parts`` more good parts and a few defective ones:

* at the nominal pose and with every part at its own random placement (shift ±2 mm, tilt
  ±5°, uniform, as :func:`station.evaluation.stability.perturb_scene`), with and without
  the placement modes of the variation model (``threshold.placement_modes``,
  :mod:`station.inspection.modes`);
* **expected** false rejects per 1000 parts (the teach report,
  :func:`station.inspection.error_rate.teach_report`) beside the **measured** ones, with
  the binomial 95 % upper bound of the measured rate;
* recall of each defect kind (found at its place), processing time per part;
* and, with the acquisition quality gate on (``quality.max_noise`` :data:`GATE_NOISE`),
  noise ×1–8: good parts rejected for defects, parts reported ``acquisition degraded:``,
  and false accepts (a defective part judged OK — the first rule: zero).
"""

from __future__ import annotations

import asyncio
import math
import time
from typing import Any

import numpy as np

from sim import Scene
from station.evaluation.acquire import Acquirer
from station.evaluation.runner import Progress, VariantRunner, _quiet
from station.evaluation.stability import perturb_noise, perturb_scene
from station.evaluation.suite import Family, load_suite
from station.inspection import modes
from station.inspection.decide import decide
from station.inspection.error_rate import teach_report
from station.inspection.quality import QualitySpec
from station.inspection.recipes import ThresholdSpec

__all__ = ["DRAWN_LENS", "FAMILIES", "GATE_NOISE", "RATE", "TEACH_PARTS", "markdown", "run_rates"]

#: The stated per-part false-reject rate of every recipe of the run.
RATE = 0.001
#: Good parts each recipe is taught on (the issue's "≤ 16 parts of its own lot").
TEACH_PARTS = 16
#: The quality gate's noise limit (× the taught level) for the noise rows.
GATE_NOISE = 2.0
_VARIANT = "CMD k·σ per pixel"


def _drawn_defects() -> list[dict[str, Any]]:
    out = []
    for ring, r in enumerate((2.0, 4.5, 6.5, 8.5)):
        for j in range(6):
            a = math.radians(60 * j + 30 * ring)
            kind = "bubble" if (j + ring) % 2 == 0 else "absorber"
            out.append({"kind": kind, "name": f"{kind}-{6 * ring + j}", "radius_mm": 0.1,
                        "center_mm": [round(r * math.cos(a), 3), round(r * math.sin(a), 3),
                                      0.0]})
    return out


#: The drawn lens type (no scene file holds it) and its sampling.
DRAWN_LENS: dict[str, Any] = {
    "name": "rates-lens-ok", "seed": 11,
    "description": "drawn 25 mm lens, R 44 / -95 mm, 4.5 mm, n 1.58 (station bench rates)",
    "object": {"kind": "lens", "diameter_mm": 25.0, "center_thickness_mm": 4.5,
               "front_radius_mm": 44.0, "back_radius_mm": -95.0, "ior": 1.58},
    "variation": {"radius_rel_sigma": 0.002, "thickness_sigma_mm": 0.01,
                  "ior_sigma": 0.0002, "shift_sigma_mm": 0.02},
    "scanner": {"field_mm": [32, 32], "spatial": [128, 128], "angular": [3, 3],
                "max_angle_deg": 20, "beam_diameter_mm": 0.3, "rays_per_beam": 16},
}


FAMILIES = ("drawn lens", "gob", "headlamp")


def _families(suite: Any, names: tuple[str, ...]) -> list[tuple[Family, Scene, Scene]]:
    good = Scene.model_validate(DRAWN_LENS)
    bad = good.with_updates(name="rates-lens-small", defects=_drawn_defects())
    lens = Family(name="drawn lens", good="lens-biconvex-ok",
                  scanner={"spatial": [128, 128], "field_mm": [32, 32], "angular": [3, 3]})
    out: list[tuple[Family, Scene, Scene]] = [(lens, good, bad)] if FAMILIES[0] in names \
        else []
    for name in (n for n in FAMILIES[1:] if n in names):
        fam = next(f for f in suite.families if f.name == name)
        out.append((fam, fam.good_scene(), fam.parts[0].load()))
    return out


def _binomial_upper(k: int, n: int) -> float:
    """95 % one-sided upper bound of a rate with ``k`` of ``n`` (Clopper–Pearson)."""
    from scipy import stats

    return 1.0 if k >= n else float(stats.beta.ppf(0.95, k + 1, n - k))


async def _case(suite: Any, family: Family, good: Scene, bad: Scene, *, placed: bool,
                with_modes: bool, parts: int, bad_parts: int, progress: Progress,
                ) -> tuple[dict[str, Any], VariantRunner]:
    variant = next(v for v in suite.variants if v.label == _VARIANT)
    runner = VariantRunner(suite, family.model_copy(update={"teach_parts": TEACH_PARTS}),
                           variant, Acquirer(suite.noise))
    runner.good = good
    runner.acquisition = runner._acquisition(good)

    def at(scene: Scene, k: int) -> Scene:
        return perturb_scene(scene, "placement", 1.0, index=k) if placed else scene

    plain = runner._recipe
    rate = ThresholdSpec(strategy="sigma", per_pixel=True, false_reject_rate=RATE, dilate_px=0,
                         placement_modes=modes.MAX_MODES if with_modes else 0)
    # the lot is taught by the recipe that judges (its rate and modes shape what is taught)
    runner._recipe = lambda spec: plain(rate)  # type: ignore[method-assign,assignment]
    await runner.teach(scenes=[at(good.instance(k), k) for k in range(TEACH_PARTS)])
    runner.recipe = runner._recipe(rate)
    rejected, times, samples, reasons = 0, [], [], set[str]()
    for i in range(parts):
        k = 1000 + i
        acq, _ = await runner.acquire(at(good.instance(k), k), "rates-lot", k)
        processed, elapsed = runner.process(acq)
        d = decide(processed, runner.recipe, runner.taught)
        rejected += d.verdict != "OK"
        if d.reason and len(reasons) < 3:
            reasons.add(d.reason[:120])
        times.append(elapsed)
        samples.append(int(np.count_nonzero(processed.mask)))
        if i % 25 == 24:
            progress(f"{family.name} · {'placed' if placed else 'nominal'} · "
                     f"{'modes' if with_modes else 'no modes'} · {i + 1}/{parts}")
    found: dict[str, list[bool]] = {}
    for j in range(bad_parts):
        k = 5000 + j
        out = await runner.run_part(at(bad.instance(k), k), "rates-bad", k)
        for t in out.defects:
            found.setdefault(t["kind"], []).append(bool(t["found"]))
    m = modes.mode_count(runner.taught)
    report = teach_report(runner.recipe.threshold, TEACH_PARTS, int(np.median(samples)), m)
    return {"family": family.name, "placement": "±2 mm, ±5°" if placed else "nominal",
            "modes": m, "with_modes": with_modes, "teach_parts": TEACH_PARTS,
            "expected_per_1000": 1000 * report.expected_false_reject_rate,
            "multiplier": report.multiplier, "parts": parts, "rejected": rejected,
            "upper_per_1000": 1000 * _binomial_upper(rejected, parts),
            "found": {k: [sum(v), len(v)] for k, v in sorted(found.items())},
            "process_ms": 1e3 * float(np.median(times)), "reasons": sorted(reasons)}, runner


async def _noise_rows(suite: Any, runner: VariantRunner, family: Family, good: Scene,
                      bad: Scene, parts: int, bad_parts: int) -> list[dict[str, Any]]:
    runner.recipe = runner.recipe.model_copy(update={"quality": QualitySpec(
        max_noise=GATE_NOISE)})
    rows = []
    for scale in (1.0, 2.0, 4.0, 8.0):
        noise = perturb_noise(suite.noise, "noise_scale", scale)
        defects_good, degraded, accepted, levels, reasons = 0, 0, 0, [], set[str]()
        for i in range(parts):
            acq, _ = await runner.acquire(good.instance(2000 + i), "rates-noise", 2000 + i,
                                          noise)
            d = decide(runner.process(acq)[0], runner.recipe, runner.taught)
            degraded += (d.reason or "").startswith("acquisition degraded")
            if d.verdict != "OK" and not (d.reason or "").startswith("acquisition degraded"):
                defects_good += 1
                if len(reasons) < 3:
                    reasons.add((d.reason or "")[:120])
            if d.noise is not None and math.isfinite(d.noise.level):
                levels.append(d.noise.level)
        for j in range(bad_parts):
            acq, _ = await runner.acquire(bad.instance(6000 + j), "rates-noise-bad", 6000 + j,
                                          noise)
            d = decide(runner.process(acq)[0], runner.recipe, runner.taught)
            accepted += d.verdict == "OK"
            degraded += (d.reason or "").startswith("acquisition degraded")
        rows.append({"family": family.name, "noise": scale, "parts": parts + bad_parts,
                     "good_rejected_for_defects": defects_good, "degraded": degraded,
                     "false_accepts": accepted, "reasons": sorted(reasons),
                     "noise_level": [round(min(levels), 2), round(max(levels), 2)]
                     if levels else None})
    return rows


async def _run(parts: int, bad_parts: int, noise_parts: int, families: tuple[str, ...],
               progress: Progress) -> dict[str, Any]:
    unknown = [f for f in families if f not in FAMILIES]
    if unknown:
        raise ValueError(f"unknown rates families {unknown}; known: {', '.join(FAMILIES)}")
    suite = load_suite("quick")
    t0 = time.perf_counter()
    cases, noise = [], []
    for family, good, bad in _families(suite, families):
        for placed in (False, True):
            for with_modes in (False, True):
                row, runner = await _case(suite, family, good, bad, placed=placed,
                                          with_modes=with_modes, parts=parts,
                                          bad_parts=bad_parts, progress=progress)
                cases.append(row)
                progress(f"{row['family']} · {row['placement']} · modes {row['modes']}: "
                         f"{row['rejected']}/{parts} rejected, found {row['found']}")
                if not placed and with_modes:
                    noise += await _noise_rows(suite, runner, family, good, bad,
                                               noise_parts, bad_parts)
    return {"rate": RATE, "teach_parts": TEACH_PARTS, "gate_noise": GATE_NOISE,
            "cases": cases, "noise": noise, "wall_s": time.perf_counter() - t0}


def run_rates(parts: int = 100, bad_parts: int = 3, noise_parts: int = 20,
              families: tuple[str, ...] = FAMILIES, progress: Progress = _quiet,
              ) -> dict[str, Any]:
    """The run (see the module); JSON-ready. ``parts``: good parts judged per case;
    ``families``: a subset of :data:`FAMILIES`."""
    return asyncio.run(_run(parts, bad_parts, noise_parts, tuple(families), progress))


def markdown(res: dict[str, Any]) -> str:
    """The two tables of a :func:`run_rates` result."""
    lines = [f"Stated rate {res['rate']:g} per part, taught on {res['teach_parts']} good parts "
             "of the lot (each at its own placement where placed); CMD 3×3 bins.", "",
             "| family | placement | modes | expected FR / 1000 | measured FR | "
             "95 % bound / 1000 | recall | processing [ms] |",
             "|---|---|---:|---:|---:|---:|---|---:|"]
    for c in res["cases"]:
        recall = ", ".join(f"{k} {f}/{n}" for k, (f, n) in c["found"].items())
        lines.append(f"| {c['family']} | {c['placement']} | {c['modes']} | "
                     f"{c['expected_per_1000']:.2f} | {c['rejected']}/{c['parts']} | "
                     f"{c['upper_per_1000']:.0f} | {recall} | {c['process_ms']:.0f} |")
    lines += ["", f"Acquisition gate on (`quality.max_noise: {res['gate_noise']:g}`), nominal "
              "pose, placement modes on:", "",
              "| family | noise | parts | good parts rejected for defects | "
              "acquisition degraded | false accepts | noise figure (good parts) |",
              "|---|---:|---:|---:|---:|---:|---|"]
    for r in res["noise"]:
        lv = "–" if not r["noise_level"] else f"{r['noise_level'][0]}–{r['noise_level'][1]}"
        lines.append(f"| {r['family']} | ×{r['noise']:g} | {r['parts']} | "
                     f"{r['good_rejected_for_defects']} | {r['degraded']} | "
                     f"{r['false_accepts']} | {lv} |")
    return "\n".join(lines) + "\n"

"""Detection limit against cycle time: the smallest defect each recipe finds, and what the
recipe costs — for the scanner family (CMD 9×9, CMD 3×3, EMD, PSD) and the camera family
(bright field, inverse light field, ScatterCount).

For each method variant and each setting of the knob, one *work unit* teaches the variant
on the family's good parts, runs a lot of defect-free parts (false rejects) and then one
part per defect kind and radius (a single defect of that kind at a fixed place). The knob
is the sampling: the scanner's spatial sampling (lines × points), the camera's pixel pitch
on the object (the field stays 28.8 mm); the detector's bins are part of the variant
(CMD 9×9 / 3×3) and ScatterCount's source blocks of its own. The **detection limit** of a
kind is the smallest radius from which on every larger radius is found, provided the lot
has no false reject (a recipe that rejects good parts has no detection limit: it is not
usable). The **cycle time** of the recipe is its modelled acquisition plus the measured
processing time (CPU time of ``process``, best of three: least disturbed by other load):

* scanner: one exposure per sample (``lines × points × exposure_us``; the line flyback is
  left out);
* camera: one frame per image at :data:`CAMERA_FPS` (the 30 frames per second the thesis
  assumes, 4.5 and 7.3), or the exposure where that is longer, times the images the
  acquisition reports — bright field one per part, inverse light field two when it
  registers the part (the pose image, then the taught field moved to the part; one with
  ``registration.enabled: false``; the field itself is taught once per recipe),
  ScatterCount a dark frame plus its Hadamard series.

The scanner methods are acquired directly from the renders with the simulated devices'
noise (:mod:`station.evaluation.acquire`), the camera methods through the simulated
camera and light-field generator (their acquisition is a sequence of patterns).

Design choice: a work unit is a plain function of JSON-ready arguments returning a
JSON-ready dict (:func:`run_unit`), so the sweep spreads over the scale-out engine
(:mod:`station.evaluation.engine`) unchanged: :func:`run_detection_limit` runs the units
one after the other here, or on a Dask cluster with ``engine=``. :func:`plan` gives the
quick sweep (``make bench``: a few minutes on two cores) or the full one (24 lot parts).
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from station.evaluation.acquire import DIRECT_METHODS, Acquirer, DeviceSession
from station.evaluation.limit_report import best_per_method, chart, charts, markdown
from station.evaluation.runner import Progress, VariantRunner, _quiet
from station.evaluation.stability import perturb_scene
from station.evaluation.suite import Suite, ThresholdChoice, load_suite
from station.inspection.methods import get_method

__all__ = ["CAMERA_FPS", "CAMERA_VARIANTS", "PLACEMENT", "PLACEMENT_TEACH_PARTS",
           "PLACEMENT_VARIANTS", "SCANNER_VARIANTS", "best_per_method", "chart", "charts",
           "markdown", "plan", "run_detection_limit", "run_unit", "summarise"]

#: The defect's place on the lens (mm, x y z): off the axis, away from the rim.
_CENTER_MM = (-3.0, 2.5, 0.0)
#: Frames per second of the camera in the cycle-time model (thesis 4.5: "a camera frame
#: rate of 30 frames per second"; 7.3: "a state-of-the-art camera with an acquisition
#: rate of 30 Hz").
CAMERA_FPS = 30.0
#: The camera's field on the object (mm): the lens scenes' 96 pixels of 0.3 mm.
_CAMERA_FIELD_MM = 28.8
#: The method families of the chart and the variants (suite labels) each one sweeps.
SCANNER_VARIANTS = ("CMD", "CMD 3×3", "EMD", "PSD")
CAMERA_VARIANTS = ("bright field", "inverse LF", "ScatterCount")
#: Every camera unit: a frame may take long to render on a loaded machine (the simulated
#: camera renders each pattern's image); the wait changes no result.
_CAMERA_ACQUISITION: dict[str, Any] = {"timeout_s": 60.0}
#: Where the station's shipped recipe judges differently from the suite's default (taught
#: maximum): ScatterCount as ``config/recipes/lens-ltm-count.yaml`` — the taught per-pixel
#: count + k·σ (the lens's steep rim spreads clean lines of sight too) and the part found
#: against the free field through the display's pitch.
_CAMERA_RECIPES: dict[str, dict[str, Any]] = {
    "ltm-count": {"acquisition": {"display_pixel_mm": 0.3},
                  "threshold": {"strategy": "sigma", "k": 6.0, "per_pixel": True,
                                "dilate_px": 1}},
}
#: The placement group's variants (the taught per-pixel variation model, which the line's
#: placement scatter widens), the lot it is taught on (each part at its own placement,
#: as a plant teaches) and the scatter (shift mm in x and y, tilt ° about x and y).
PLACEMENT_VARIANTS = ("CMD k·σ per pixel", "EMD k·σ per pixel")
PLACEMENT_TEACH_PARTS = 16
PLACEMENT = (2.0, 5.0)
#: Seed offset of a defective part's placement draw (lot parts use their own index).
_DEFECT_DRAW = 200_003


def _camera_knob(pixel_mm: float) -> dict[str, Any]:
    n = round(_CAMERA_FIELD_MM / pixel_mm)
    return {"shape": [n, n], "pixel_mm": pixel_mm}


def plan(suite: Suite, *, full: bool = False, family: str = "lens",
         variants: tuple[str, ...] | None = None,
         camera_variants: tuple[str, ...] | None = None,
         placement_variants: tuple[str, ...] | None = None) -> list[dict[str, Any]]:
    """The work units of the sweep (JSON-ready dicts), one per variant and knob value.

    The suite's thresholds (taught maximum; ScatterCount: the shipped recipe's taught
    per-pixel k·σ). Quick (default): scanner at 48² and 64² samples, camera at 0.4 and
    0.3 mm pixels, radii 0.4–0.05 mm in four steps, bubble and opaque absorber, 4 lot
    parts. Full: scanner 48², 64², 96²; camera 0.4, 0.3, 0.2 mm; ScatterCount also on
    7×7 source blocks (63 images instead of 255); radii 0.5–0.05 mm in six steps; 24 lot
    parts. ``variants`` / ``camera_variants`` (suite labels) default to
    :data:`SCANNER_VARIANTS` / :data:`CAMERA_VARIANTS`; ``()`` leaves a family out.

    The ``placement`` group (``placement_variants``, default :data:`PLACEMENT_VARIANTS`):
    the taught variation model at the same samplings, taught on
    :data:`PLACEMENT_TEACH_PARTS` good parts, once with every part at the nominal pose and
    once with every part — teach lot, judged lot and each defective part — at its own
    random placement within :data:`PLACEMENT` (uniform shift and tilt, drawn from the
    part's index), so the two limits differ by what placement costs.
    """
    variants = SCANNER_VARIANTS if variants is None else variants
    camera_variants = CAMERA_VARIANTS if camera_variants is None else camera_variants
    placement_variants = PLACEMENT_VARIANTS if placement_variants is None \
        else placement_variants
    by_label = {v.label: v for v in suite.variants}
    unknown = [v for v in (*variants, *camera_variants, *placement_variants)
               if v not in by_label]
    if unknown:
        raise ValueError(f"variants {unknown} are not in suite {suite.name!r}")
    wrong = [v for v in (*variants, *placement_variants)
             if by_label[v].method not in DIRECT_METHODS]
    wrong += [v for v in camera_variants if by_label[v].method in DIRECT_METHODS]
    if wrong:
        raise ValueError(f"variants {wrong} are in the other method family")
    if family not in {f.name for f in suite.families}:
        raise ValueError(f"family {family!r} is not in suite {suite.name!r}")
    spatial = (48, 64, 96) if full else (48, 64)
    pitches = (0.4, 0.3, 0.2) if full else (0.4, 0.3)
    radii = (0.5, 0.4, 0.3, 0.2, 0.1, 0.05) if full else (0.4, 0.2, 0.1, 0.05)
    common = {"suite": suite.name, "family": family, "kinds": ["bubble", "absorber"],
              "radii_mm": list(radii), "lot_parts": 24 if full else 4,
              "center_mm": list(_CENTER_MM)}
    units = [{**common, "group": "scanner", "variant": v, "knob": f"{n}²", "spatial": [n, n],
              "acquisition": {"spatial": [n, n]}, "scene_camera": None}
             for v in variants for n in spatial]
    units += [{**common, "group": "placement", "variant": v, "spatial": [n, n],
               "knob": f"{n}², {'placed' if placed else 'nominal'}",
               "series": f"{v}, {'±2 mm ±5°' if placed else 'nominal pose'}",
               "acquisition": {"spatial": [n, n]}, "scene_camera": None,
               "teach_parts": PLACEMENT_TEACH_PARTS,
               "placement": list(PLACEMENT) if placed else None}
              for v in placement_variants for placed in (False, True) for n in spatial]
    for v in camera_variants:
        for p in pitches:
            knobs: list[tuple[dict[str, Any], str]] = [({}, f"{p:g} mm px")]
            if full and by_label[v].method == "ltm-count":
                knobs.append(({"blocks": [7, 7]}, f"{p:g} mm px, 7×7 blocks"))
            extra = _CAMERA_RECIPES.get(by_label[v].method, {})
            units += [{**common, "group": "camera", "variant": v, "knob": label,
                       "acquisition": {**_CAMERA_ACQUISITION, **extra.get("acquisition", {}),
                                       **acq},
                       "threshold": extra.get("threshold"), "scene_camera": _camera_knob(p)}
                      for acq, label in knobs]
    return units


async def _run_unit_async(suite: Suite, unit: dict[str, Any], progress: Progress,
                          ) -> dict[str, Any]:
    family = next(f for f in suite.families if f.name == unit["family"])
    base = next(v for v in suite.variants if v.label == unit["variant"])
    if unit.get("scene_camera"):
        # The camera's sampling is the scene's (the simulated camera renders it): every
        # part of the unit — lot and defective parts are derived from the good scene —
        # is seen at the unit's pixel pitch.
        family = family.model_copy(update={"good_changes": {
            **family.good_changes, "camera": dict(unit["scene_camera"])}})
    if unit.get("teach_parts"):
        family = family.model_copy(update={"teach_parts": int(unit["teach_parts"])})
    acquisition = {**base.acquisition, **unit.get("acquisition", {})}
    update: dict[str, Any] = {"acquisition": acquisition}
    if unit.get("threshold"):
        update["threshold"] = ThresholdChoice(**unit["threshold"])
    variant = base.model_copy(update=update)
    direct = variant.method in DIRECT_METHODS
    good = family.good_scene()
    session = None if direct else DeviceSession(get_method(variant.method), suite.noise,
                                                good, seed=suite.seed)
    if session is not None:
        await session.__aenter__()
        assert session.ctx is not None

        async def present(scene: str | None, what: str) -> None:
            # The reference of a method that teaches on one (inverse LF) is the good part
            # at the unit's sampling, not the scene file of that name.
            session.bench.place_part(good)

        session.ctx.present = present
    try:
        return await _measure(suite, family, variant, unit, session, progress)
    finally:
        if session is not None:
            await session.__aexit__(None, None, None)


async def _measure(suite: Suite, family: Any, variant: Any, unit: dict[str, Any],
                   session: DeviceSession | None, progress: Progress) -> dict[str, Any]:
    runner = VariantRunner(suite, family, variant, Acquirer(suite.noise),
                           acquire_mode="direct" if session is None else "devices",
                           session=session)
    tag = f"{variant.label} {unit['knob']}"
    good = runner.good
    scatter = unit.get("placement")

    def placed(scene: Any, index: int) -> Any:
        if not scatter:
            return scene
        return perturb_scene(scene, "placement", 1.0, index=index,
                             placement=(float(scatter[0]), float(scatter[1])))

    await runner.teach(lambda text: progress(f"{tag} · {text}"),
                       scenes=[placed(good.instance(k), k) for k in range(family.teach_parts)])
    lot = []
    for i in range(int(unit["lot_parts"])):
        progress(f"{tag} · lot part {i + 1}/{unit['lot_parts']}")
        k = family.teach_parts + i
        lot.append(await runner.run_part(placed(good.instance(k), k), "limit-lot", k))
    false_rejects = float(np.mean([p.verdict == "NOK" for p in lot])) if lot else 0.0
    found: dict[str, dict[str, bool]] = {}
    cnr: dict[str, dict[str, float | None]] = {}
    for kind in unit["kinds"]:
        found[kind], cnr[kind] = {}, {}
        for j, r in enumerate(unit["radii_mm"]):
            progress(f"{tag} · {kind} r = {r} mm")
            scene = good.with_updates(name=f"{good.name}-{kind}-{r:g}", variation={},
                                      defects=[{"kind": kind, "name": f"{kind}-{r:g}",
                                                "center_mm": list(unit["center_mm"]),
                                                "radius_mm": float(r)}])
            draw = _DEFECT_DRAW + 100 * unit["kinds"].index(kind) + j
            out = await runner.run_part(placed(scene, draw), f"limit-{kind}-{r:g}", 0)
            d = out.defects[0] if out.defects else {"found": False, "cnr": None}
            found[kind][f"{r:g}"] = bool(d["found"])
            cnr[kind][f"{r:g}"] = d["cnr"]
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
    exposure_us = float(runner.recipe.acquisition.get("exposure_us", 10.0))
    if unit["group"] == "scanner":
        m, n = unit["spatial"]
        images = m * n
        acquisition_s = images * exposure_us * 1e-6
    else:
        images = int(acq.meta.get("images", 1))
        acquisition_s = images * max(1.0 / CAMERA_FPS, exposure_us * 1e-6)
    return {**unit, "method": variant.method, "false_reject_rate": false_rejects,
            "lot_reasons": sorted({p.reason for p in lot if p.reason})[:3],
            "found": found, "cnr": cnr, "images": images, "acquisition_s": acquisition_s,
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
                        progress: Progress = _quiet, engine: dict[str, Any] | None = None,
                        units: list[dict[str, Any]] | None = None,
                        on_result: Callable[[dict[str, Any]], None] | None = None,
                        ) -> dict[str, Any]:
    """Every unit of :func:`plan` (or ``units``); see :func:`summarise`. ``on_result(r)``
    gets each unit's result as it ends (a long sweep keeps what it did if stopped).

    ``engine`` ``None``: one after the other in this process. Otherwise the keyword
    arguments of the scale-out engine (``scheduler``, ``workers``, ``unit_timeout_s``):
    the units run on a Dask cluster (a LocalCluster of ``workers`` processes when no
    scheduler is given, each with the cores shared out among the workers as numba
    threads); a unit that raises or times out is listed under ``failed``.
    """
    suite = load_suite(suite_name)
    todo = plan(suite, full=full) if units is None else units
    t0 = time.perf_counter()
    failed: list[dict[str, Any]] = []
    if engine is None:
        results = []
        for u in todo:
            results.append(run_unit(u, progress))
            if on_result is not None:
                on_result(results[-1])
    else:
        from station.evaluation import engine as eng

        opts = dict(engine)
        timeout_s = float(opts.pop("unit_timeout_s", eng.DEFAULT_UNIT_TIMEOUT_S))
        keys = [f"limit-{i:03d}-" + "".join(c if c.isalnum() else "_" for c in
                                            f"{u['variant']}-{u['knob']}")
                for i, u in enumerate(todo)]

        def done(i: int, res: Any) -> None:
            bad = isinstance(res, eng.UnitFailure)
            if not bad and on_result is not None:
                on_result(res)
            progress(f"unit {i + 1}/{len(todo)} {todo[i]['variant']} {todo[i]['knob']}"
                     + (f" FAILED: {res.why}" if bad else ""))

        with eng.dask_client(opts.get("scheduler"), workers=opts.get("workers")) as client:
            out = eng.map_units(client, run_unit, todo, keys=keys, timeout_s=timeout_s,
                                on_done=done)
        results = []
        for u, r in zip(todo, out, strict=True):
            if isinstance(r, eng.UnitFailure):
                failed.append({"variant": u["variant"], "knob": u["knob"], "why": r.why})
            else:
                results.append(r)
    res = summarise(results, wall_s=time.perf_counter() - t0)
    res["failed"] = failed
    res["engine"] = "serial" if engine is None else "dask"
    return res


def summarise(results: list[dict[str, Any]], *, wall_s: float | None = None) -> dict[str, Any]:
    """The units' results with the rule of the run; the input of :func:`markdown`."""
    return {"units": results, "wall_s": wall_s,
            "rule": "detection limit = smallest radius from which every larger radius is "
                    "found, with no false reject on the lot; cycle = modelled acquisition "
                    f"(scanner: one exposure per sample; camera: one frame per image at "
                    f"{CAMERA_FPS:g} fps) + measured processing (CPU time, best of 3)"}

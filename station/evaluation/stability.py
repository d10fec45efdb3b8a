"""Stability sweeps: where each method breaks when the part, the pose or the bench drift.

For every sweep of the suite (shift, tilt, index, manufacturing variation, noise,
laser drift, defect size) and every stability variant, the thresholds taught on the
*nominal* lot are kept and, for each value of the perturbation, a perturbed lot gives
the reject rate (on defect-free parts: false rejects, except for the index sweep,
where rejecting is the right answer) and the perturbed defective part gives the
CNR of its defects and whether they were found.

The *breakdown point* is the first value, in the sweep's order (the suite lists them
from nominal outwards), where the method stops doing what it did at the nominal
value: more than ``BREAKDOWN_FRR`` of the defect-free parts rejected, or a defect it
revealed at nominal (found, CNR ≥ 5) missed or below the Rose criterion.

A sweep with ``reteach`` prepares the recipe again on each value's own good parts (a
plant teaches on the lot it produces): it tells whether the method works on such a lot,
where the default tells whether a recipe survives the lot drifting away from the one it
was taught on.

Design choice: the perturbation is applied to the scene (pose, object, variation,
defects) or to the noise model, never to the images, so what breaks is the physics
the method relies on, exactly as on the bench.
"""

from __future__ import annotations

import asyncio
import copy
import time
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager
from typing import Any

import numpy as np

from drivers.errors import StationError
from pipeline.metrics import ROSE_CNR
from sim.scene import Scene
from station.evaluation.acquire import DIRECT_METHODS, Acquirer, DeviceSession
from station.evaluation.runner import Progress, VariantRunner, _quiet
from station.evaluation.suite import Family, NoiseModel, Suite, Sweep, Variant, scanner_label
from station.inspection.methods import get_method, method_names

__all__ = ["BREAKDOWN_FRR", "perturb_noise", "perturb_scene", "run_stability"]

#: Share of defect-free parts rejected above which a method counts as broken down.
BREAKDOWN_FRR = 0.1

_RADIUS_KINDS = ("bubble", "absorber", "surface_cut")


#: Seed offset of the defective part's placement draw (the lot's parts use their index).
_PART_DRAW = 100_003


def perturb_scene(scene: Scene, parameter: str, value: float, *, index: int = 0,
                  placement: tuple[float, float] = (2.0, 5.0)) -> Scene:
    """``scene`` with one perturbation applied (see :class:`~station.evaluation.suite.Sweep`).

    ``variation_scale`` scales the lot's variation, so apply it before ``instance``.
    Noise parameters and ``teach_parts`` leave the scene unchanged. ``placement`` moves the
    part by a random shift within ±value·``placement[0]`` mm (x and y) and tilt within
    ±value·``placement[1]`` degrees (about x and y), uniform, drawn from ``index`` (the
    same part index gives the same placement).
    """
    sx, sy, sz = scene.pose.shift_mm
    tx, ty = scene.pose.tilt_deg
    if parameter == "placement":
        u = np.random.default_rng([int(index), 29]).uniform(-1.0, 1.0, 4) * float(value)
        return scene.with_updates(pose={
            "shift_mm": (sx + u[0] * placement[0], sy + u[1] * placement[0], sz),
            "tilt_deg": (tx + u[2] * placement[1], ty + u[3] * placement[1])})
    if parameter == "shift_x_mm":
        return scene.with_updates(pose={"shift_mm": (sx + value, sy, sz)})
    if parameter == "shift_z_mm":
        return scene.with_updates(pose={"shift_mm": (sx, sy, sz + value)})
    if parameter == "tilt_deg":
        return scene.with_updates(pose={"tilt_deg": (tx + value, ty)})
    if parameter == "ior_rel":
        return scene.with_updates(object={"ior": scene.object.ior * (1.0 + value)})
    if parameter == "variation_scale":
        v = scene.variation.model_dump()
        return scene.with_updates(variation={k: x * value for k, x in v.items()})
    if parameter == "defect_radius_mm":
        defects = [d.model_dump() for d in scene.defects]
        for d in defects:
            if d["kind"] in _RADIUS_KINDS:
                d["radius_mm"] = value
        return scene.with_updates(defects=defects)
    if parameter in ("noise_scale", "laser_drift", "teach_parts"):
        return scene
    raise ValueError(f"unknown sweep parameter {parameter!r}")


def perturb_noise(noise: NoiseModel, parameter: str, value: float) -> NoiseModel:
    """The noise model for one sweep value (photon budget ÷ value², drift = value)."""
    if parameter == "noise_scale":
        if value <= 0:
            raise ValueError(f"noise_scale must be > 0, got {value}")
        return noise.model_copy(update={"full_well_e": noise.full_well_e / value**2,
                                        "read_noise_counts": noise.read_noise_counts * value})
    if parameter == "laser_drift":
        return noise.model_copy(update={"laser_drift": float(value)})
    return noise


def _breakdown(sweep: Sweep, points: list[dict[str, Any]]) -> dict[str, Any] | None:
    """First point where the method stops doing what it did at the nominal (first) value."""
    if not points:
        return None
    nominal = points[0]
    # Only defects the method revealed at nominal can be lost; one it never saw is a
    # limitation of the method (reported by the accuracy run), not an instability.
    seen = [i for i, (c, f) in enumerate(zip(nominal["cnr_all"], nominal["found_all"],
                                             strict=True))
            if f and c is not None and c >= ROSE_CNR]
    for p in points:
        why = []
        if sweep.parameter != "ior_rel" and p["reject_rate"] > BREAKDOWN_FRR:
            why.append(f"false-reject rate {p['reject_rate']:.0%} > {BREAKDOWN_FRR:.0%}")
        lost = [i for i in seen if not p["found_all"][i]]
        faint = [i for i in seen if p["found_all"][i]
                 and (p["cnr_all"][i] is None or p["cnr_all"][i] < ROSE_CNR)]
        if lost:
            why.append(f"{len(lost)} defect(s) seen at nominal missed")
        if faint:
            why.append(f"{len(faint)} defect(s) below the Rose criterion")
        if why:
            return {"value": p["value"], "why": "; ".join(why)}
    return None


def _good_parts(good: Scene, sweep: Sweep, value: float, ks: range) -> list[Scene]:
    """Good parts number ``ks`` of the lot perturbed by ``sweep.parameter`` = ``value``."""
    if sweep.parameter == "variation_scale":
        base = perturb_scene(good, sweep.parameter, value)
        return [base.instance(k) for k in ks]
    return [perturb_scene(good.instance(k), sweep.parameter, value, index=k,
                          placement=(sweep.placement_mm, sweep.placement_deg)) for k in ks]


def _teach_range(family: Family, sweep: Sweep, value: float) -> range:
    """The good parts a sweep value is taught on (the first n for ``teach_parts``)."""
    return range(int(value) if sweep.parameter == "teach_parts" else family.teach_parts)


def _lot_start(family: Family, sweep: Sweep) -> int:
    """The first good part of the judged lot: past every part any value is taught on."""
    if sweep.parameter == "teach_parts":
        return max(family.teach_parts, *(int(v) for v in sweep.values))
    return family.teach_parts


async def _retaught(runner: VariantRunner, sweep: Sweep, value: float, noise: NoiseModel,
                    progress: Progress) -> VariantRunner:
    """A copy of ``runner`` with its recipe prepared on the perturbed lot's teach parts."""
    if runner.method.needs_teach:
        raise ValueError(f"sweep {sweep.parameter!r} re-teaches the recipe, and method "
                         f"{runner.variant.method!r} teaches through the devices: not "
                         "supported by the stability bench")
    out = copy.copy(runner)
    teach = _good_parts(runner.family.good_scene(), sweep, value,
                        _teach_range(runner.family, sweep, value))
    progress(f"{sweep.parameter} = {value:g} · {runner.variant.label} · re-teaching")
    await out.teach(progress, scenes=teach, noise=noise)
    return out


async def _sweep_variant(runner: VariantRunner, sweep: Sweep, progress: Progress,
                         ) -> dict[str, Any]:
    suite, family = runner.suite, runner.family
    good_nominal = family.good_scene()
    part_nominal = sweep.part.load()
    part_scanner = sweep.part.scanner
    if sweep.scanner and "scanner" in runner.method.devices:
        # The sweep's own acquisition (a field that holds its lot): taught again with it,
        # on the nominal lot (or on each value's lot, re-teaching), so every value meets a
        # recipe of that acquisition.
        runner = copy.copy(runner)
        runner.acquisition = runner._acquisition(runner.good, sweep.scanner)
        if not sweep.reteach:
            progress(f"{sweep.parameter} · {runner.variant.label} · teaching with "
                     f"{scanner_label(sweep.scanner)}")
            await runner.teach(progress)
        part_scanner = {**sweep.scanner, **sweep.part.scanner}
    taught_on_nominal = runner
    points = []
    for value in sweep.values:
        progress(f"{sweep.parameter} = {value:g} · {runner.variant.label}")
        noise = perturb_noise(suite.noise, sweep.parameter, value)
        if sweep.reteach:
            runner = await _retaught(taught_on_nominal, sweep, value, noise, progress)
        start = _lot_start(family, sweep)
        if sweep.parameter == "defect_radius_mm":
            lot_scenes = []  # the lot is unchanged by the defect's size
        else:
            lot_scenes = _good_parts(good_nominal, sweep, value,
                                     range(start, start + sweep.lot_parts))
        lot = [await runner.run_part(s, f"sweep-lot-{sweep.parameter}", start + i,
                                     noise=noise) for i, s in enumerate(lot_scenes)]
        part_scene = perturb_scene(part_nominal, sweep.parameter, value, index=_PART_DRAW,
                                   placement=(sweep.placement_mm, sweep.placement_deg))
        part = await runner.run_part(part_scene, f"sweep-part-{sweep.parameter}", 0, noise=noise,
                                     part_scanner=part_scanner)
        cnrs = [d["cnr"] for d in part.defects if d["cnr"] is not None]
        points.append({
            "cnr_all": [d["cnr"] for d in part.defects],
            "found_all": [d["found"] for d in part.defects],
            "value": value,
            "reject_rate": float(np.mean([p.verdict == "NOK" for p in lot])) if lot else 0.0,
            "reasons": sorted({p.reason for p in lot if p.reason})[:3],
            "cnr_median": float(np.median(cnrs)) if cnrs else None,
            "cnr": cnrs,
            "recall": float(np.mean([d["found"] for d in part.defects])) if part.defects
            else None,
            "part_verdict": part.verdict,
            "part_reason": part.reason,
        })
    return {"variant": runner.variant.label, "method": runner.variant.method,
            "points": points, "breakdown": _breakdown(sweep, points)}


_SCANNER_NOISE = ("noise_scale", "laser_drift")


def selected_variants(suite: Suite, missing: list[dict[str, str]]) -> Iterator[Variant]:
    """The suite's stability variants, in its order, whose method is registered.

    An unregistered one is added to ``missing`` as the iteration reaches it, before any
    later variant is yielded: the serial and the distributed run list ``missing`` alike.
    """
    labels = set(suite.stability_variants) or {v.label for v in suite.variants}
    known = set(method_names())
    for variant in suite.variants:
        if variant.label not in labels:
            continue
        if variant.method not in known:
            missing.append({"variant": variant.label, "method": variant.method,
                            "why": "method not registered in station.inspection.methods"})
            continue
        yield variant


def is_direct(variant: Variant, acquire_mode: str) -> bool:
    """Whether ``variant`` is acquired by direct rendering (else through the devices)."""
    return acquire_mode == "direct" and variant.method in DIRECT_METHODS


def sweeps_for(suite: Suite, variant: Variant, family: Family, *,
               direct: bool) -> list[tuple[int, Sweep]]:
    """The sweeps (index into ``suite.sweeps``, sweep) run for ``variant`` on ``family``:
    the scanner's noise sweeps do not apply to a method acquired through the devices, and
    a sweep that lists its variants runs only those."""
    if variant.families and family.name not in variant.families:
        return []
    return [(i, sw) for i, sw in enumerate(suite.sweeps) if sw.family == family.name
            and (not sw.variants or variant.label in sw.variants)
            and (direct or sw.parameter not in _SCANNER_NOISE)]


@asynccontextmanager
async def taught_runner(suite: Suite, family: Family, variant: Variant, acquirer: Acquirer,
                        *, acquire_mode: str, progress: Progress = _quiet,
                        ) -> AsyncIterator[VariantRunner]:
    """A :class:`VariantRunner` taught on the nominal lot, with the devices' session (for
    a method not rendered directly) open until the block ends."""
    session = None if is_direct(variant, acquire_mode) else DeviceSession(
        get_method(variant.method), suite.noise, family.good_scene(), seed=suite.seed)
    try:
        if session is not None:
            await session.__aenter__()
        runner = VariantRunner(suite, family, variant, acquirer,
                               acquire_mode=acquire_mode, session=session)
        await runner.teach(progress)
        yield runner
    finally:
        if session is not None and session.ctx is not None:
            await session.__aexit__(None, None, None)


def stability_result(suite: Suite, curves: dict[int, list[dict[str, Any]]],
                     missing: list[dict[str, str]], wall_s: float) -> dict[str, Any]:
    """The JSON-ready stability result from the curves of each sweep (by its index)."""
    sweeps_out = [{"parameter": sw.parameter, "family": sw.family, "part": sw.part.label,
                   "values": list(sw.values), "reteach": sw.reteach,
                   **({"scanner": dict(sw.scanner)} if sw.scanner else {}),
                   "curves": curves[i]}
                  for i, sw in enumerate(suite.sweeps)]
    return {"suite": suite.name, "noise_model": suite.noise.describe(),
            "breakdown_rule": f"false-reject rate > {BREAKDOWN_FRR:.0%}, or a defect revealed "
                              f"at the nominal value (found, CNR ≥ {ROSE_CNR:g}) missed or "
                              f"below the Rose criterion",
            "sweeps": sweeps_out, "missing": _dedupe(missing), "wall_s": wall_s}


async def run_stability_async(suite: Suite, *, progress: Progress = _quiet,
                              acquire_mode: str = "direct") -> dict[str, Any]:
    """All sweeps of ``suite`` for its stability variants, as one JSON-ready dict.

    Each variant is taught once per family on the nominal lot; methods acquired
    through the devices keep one :class:`~station.evaluation.acquire.DeviceSession`
    for all their sweeps. The scanner's noise sweeps do not apply to camera methods.
    """
    acquirer = Acquirer(suite.noise)
    missing: list[dict[str, str]] = []
    curves: dict[int, list[dict[str, Any]]] = {i: [] for i in range(len(suite.sweeps))}
    t0 = time.perf_counter()
    for variant in selected_variants(suite, missing):
        direct = is_direct(variant, acquire_mode)
        for family in suite.families:
            todo = sweeps_for(suite, variant, family, direct=direct)
            if not todo:
                continue
            try:
                async with taught_runner(suite, family, variant, acquirer,
                                         acquire_mode=acquire_mode, progress=progress) as runner:
                    for i, sweep in todo:
                        curves[i].append(await _sweep_variant(runner, sweep, progress))
            except (ValueError, NotImplementedError, StationError) as exc:
                missing.append({"variant": variant.label, "method": variant.method,
                                "why": str(exc)})
                progress(f"{variant.label} · unavailable: {exc}")
    return stability_result(suite, curves, missing, time.perf_counter() - t0)


def _dedupe(missing: list[dict[str, str]]) -> list[dict[str, str]]:
    seen, out = set(), []
    for m in missing:
        key = (m["variant"], m["why"])
        if key not in seen:
            seen.add(key)
            out.append({"variant": m["variant"], "method": m["method"], "why": m["why"]})
    return out


def run_stability(suite: Suite, **kwargs: Any) -> dict[str, Any]:
    """Blocking :func:`run_stability_async`."""
    return asyncio.run(run_stability_async(suite, **kwargs))

"""One part, start to end: acquire → process → decide, and teaching a recipe.

The path the daemon's job pipeline (:mod:`station.runtime.stages`), its ``prepare``
(:mod:`station.runtime.teach`) and the offline ``station inspect`` share.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

import numpy as np

from pipeline import cancel
from station.errors import TeachError
from station.inspection.decide import decide
from station.inspection.error_rate import teach_report
from station.inspection.methods import MethodContext, get_method
from station.inspection.modes import mode_count
from station.inspection.recipes import Recipe

__all__ = ["process_and_decide", "run_inspection", "teach_recipe"]


async def run_inspection(
    ctx: MethodContext, recipe: Recipe, taught: dict[str, Any]
) -> tuple[Any, Any, Any, dict[str, float]]:
    """Acquire → process → decide one part: the path the daemon and ``station inspect`` share.

    Returns ``(acquisition, processed, decision, timings_s)``.
    """
    method = get_method(recipe.method)
    ctx.taught = taught
    t0 = time.perf_counter()
    acq = await method.acquire(ctx, recipe)
    t1 = time.perf_counter()
    processed, decision = await asyncio.to_thread(process_and_decide, method, acq, taught, recipe)
    t2 = time.perf_counter()
    timings = {
        "acquisition": acq.timings_s.get("acquisition", t1 - t0),
        "transfer": acq.timings_s.get("transfer", 0.0),
        "processing": t2 - t1,
    }
    return acq, processed, decision, timings


async def teach_recipe(ctx: MethodContext, recipe: Recipe, progress) -> dict[str, np.ndarray]:
    """Prepare ``recipe``: the method's own teach, then good-part statistics for ``sigma``.

    The path the daemon's ``prepare`` and ``station inspect`` share.
    """
    method = get_method(recipe.method)
    taught: dict[str, np.ndarray] = {}
    ctx.taught = taught
    if method.needs_teach:
        taught.update(await method.teach(ctx, recipe, progress))
    if recipe.threshold.strategy == "sigma":
        taught.update(await _teach_statistics(ctx, method, recipe, taught, progress))
    taught.setdefault("_prepared_at", np.asarray(time.time()))
    return taught


async def _teach_statistics(ctx, method, recipe, taught, progress) -> dict[str, np.ndarray]:
    """Per-pixel mean, σ and maximum of the score over the recipe's defect-free teach parts,
    registered to the first (:class:`station.inspection.registration.TeachLot`)."""
    from station.inspection.registration import TeachLot

    parts = list(recipe.teach.parts) or [recipe.teach.reference]
    n = recipe.teach.n_parts or len(parts)
    if n < 2:
        raise TeachError(f"threshold 'sigma' needs at least 2 good parts, recipe gives {n}",
                         device="recipes", hint="set teach.n_parts / teach.parts")
    lot = TeachLot(recipe)
    judged: list[int] = []  # samples judged per good part, for the error-rate report
    powers: list[float] = []  # the acquisitions' beam power, for the quality gate
    for i in range(n):
        await progress(i, n, f"good part {i + 1} of {n}")
        await ctx.present_part(parts[i % len(parts)], f"good part {i + 1} of {n}")
        acq = await method.acquire(ctx, recipe)
        processed = await asyncio.to_thread(method.process, acq, taught, recipe)
        try:
            lot.add(processed)
        except ValueError as exc:
            raise TeachError(str(exc), device="recipes") from exc
        judged.append(int(np.count_nonzero(processed.mask)))
        if "beam_power" in processed.quality:
            powers.append(float(processed.quality["beam_power"]))
        if i == 0:
            _check_lot_size(recipe, n, judged[0])  # refuse before the lot is acquired
    await progress(n, n, "statistics done")
    out = lot.taught()
    if judged and max(judged) > 0:
        report = teach_report(recipe.threshold, n, int(np.median(judged)), mode_count(out))
        out.update(report.arrays())
    if powers and len(powers) == n:
        out["acq_power"] = np.asarray(float(np.median(powers)))
    return out


def _check_lot_size(recipe: Recipe, n: int, samples: int) -> None:
    """A recipe stating a false-reject rate refuses a lot too small to meet it within
    ``threshold.max_k`` (error_rate.min_teach_parts): accepting it would silently trade
    the stated rate or the sensitivity."""
    spec = recipe.threshold
    if spec.false_reject_rate is None or samples <= 0:
        return
    report = teach_report(spec, n, samples)
    if report.min_teach_parts is not None and n >= report.min_teach_parts:
        return
    need = (f"{report.min_teach_parts} good parts" if report.min_teach_parts is not None
            else "more good parts than any lot up to 1000")
    raise TeachError(
        f"a lot of {n} good parts cannot meet false_reject_rate "
        f"{spec.false_reject_rate:g} per part over {samples} judged samples within "
        f"max_k {spec.max_k:g} (its limit would be {report.multiplier:.1f}·σ): the recipe "
        f"needs {need}", device="recipes",
        hint=f"set teach.n_parts to {report.min_teach_parts or 'more'}, or raise "
        "threshold.false_reject_rate or threshold.max_k")


def process_and_decide(method, acq, taught, recipe):
    """``method.process`` then the common decide step (blocking; run it in a thread)."""
    cancel.check("processing")
    processed = method.process(acq, taught, recipe)
    cancel.check("processing")
    return processed, decide(processed, recipe, taught)

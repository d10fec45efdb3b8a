"""Run the accuracy-against-speed evaluation of a suite.

For every family (part type) and every variant (method + speed settings):

1. *teach*: the method's own ``teach`` where it needs one (through the devices), then
   the score images of ``teach_parts`` defect-free parts of the lot (part numbers
   ``0 .. teach_parts-1``) give the threshold — taught maximum × margin, or the
   station's per-pixel mean + k·σ;
2. *lot*: ``lot_parts`` further parts of the same lot (other part numbers, so other
   manufacturing variation) go through ``process`` and the station's common
   :func:`station.inspection.decide.decide`; every NOK is a false reject;
3. *defective parts*: per ground-truth defect the CNR (Eq. 6.19, background ring of
   :func:`pipeline.metrics.cnr_of_defects` inside the true part less the edge margin
   and design features), whether a
   detected component touches it (:func:`pipeline.metrics.match_detections`), the
   false detections, and the score pixels for the ROC curve.

Processing time is the wall time of ``method.process`` alone (acquisition, the
decide step and metrics are timed separately or not at all). A defect that changes
the whole part (``ior_shift``) has no local contrast: it counts as found when the
part is rejected, and has no CNR.

Design choice: everything is seeded — lot part k is ``Scene.instance(k)``, the noise of
part k is drawn from ``(suite seed, family, part, k)`` — so two runs give the same
numbers except the timings, and all variants of one part see the same noise draw.
"""

from __future__ import annotations

import asyncio
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.errors import StationError
from pipeline import metrics
from sim.scene import Scene
from station.evaluation.acquire import (
    DIRECT_METHODS,
    Acquirer,
    DeviceSession,
    camera_acquisition,
    scanner_acquisition,
)
from station.evaluation.suite import Family, NoiseModel, Suite, ThresholdChoice, Variant
from station.inspection.decide import decide, inspectable_mask
from station.inspection.lens import class_at
from station.inspection.methods import get_method, method_names
from station.inspection.methods.base import Acquisition, Processed
from station.inspection.recipes import MaskSpec, Recipe, TeachSpec, ThresholdSpec
from station.inspection.registration import TeachLot

__all__ = ["Progress", "VariantRunner", "run_accuracy", "stderr_progress"]

#: ``progress(text)``: one line per step of a long run.
Progress = Callable[[str], None]

GLOBAL_KINDS = frozenset({"ior_shift"})


def stderr_progress(prefix: str) -> Progress:
    t0 = time.perf_counter()

    def report(text: str) -> None:
        print(f"[{prefix} {time.perf_counter() - t0:7.1f} s] {text}", file=sys.stderr, flush=True)

    return report


def _quiet(text: str) -> None:
    return None


def _stable_id(text: str) -> int:
    # A seed component from a name that does not depend on Python's hash randomisation.
    return int.from_bytes(text.encode()[:8].ljust(8, b"\0"), "little") % (2**31)


@dataclass
class PartOutcome:
    """What one part gave one variant."""

    part: str
    verdict: str
    reason: str | None
    process_s: float
    defects: list[dict[str, Any]] = field(default_factory=list)  # truth: name, kind, cnr, found
    false_detections: int = 0
    n_detections: int = 0
    pos: np.ndarray | None = None  # ROC: scores at defect pixels
    neg: np.ndarray | None = None  # ROC: scores of defect-free inspectable pixels
    max_score: float = 0.0


class VariantRunner:
    """Teach and run one variant on the parts of one family.

    The same object serves the accuracy run and the stability sweeps (which perturb
    the parts and the noise but keep what was taught on the nominal lot).
    """

    def __init__(self, suite: Suite, family: Family, variant: Variant, acquirer: Acquirer,
                 *, acquire_mode: str = "direct", session: DeviceSession | None = None) -> None:
        self.suite = suite
        self.family = family
        self.variant = variant
        self.acquirer = acquirer
        self.method = get_method(variant.method)
        self.direct = acquire_mode == "direct" and variant.method in DIRECT_METHODS
        self.session = session
        if not self.direct and session is None:
            raise ValueError(f"variant {variant.label!r} needs a DeviceSession (method "
                             f"{variant.method!r} is acquired through the devices)")
        self.good = family.good_scene()
        self.acquisition = self._acquisition(self.good)
        self.choice: ThresholdChoice = variant.threshold or suite.threshold
        self.recipe = self._recipe(ThresholdSpec())
        self.taught: dict[str, np.ndarray] = {}
        self.family_id = _stable_id(family.name)

    # ------------------------------------------------------------------ recipes
    def _acquisition(self, scene: Scene, part: dict[str, Any] | None = None) -> dict[str, Any]:
        s, f, v = self.suite, self.family, self.variant
        if "scanner" in self.method.devices:
            return scanner_acquisition(scene, s.scanner, f.scanner, part or {}, v.acquisition)
        return camera_acquisition(scene, s.camera, f.camera, v.acquisition)

    def _recipe(self, threshold: ThresholdSpec) -> Recipe:
        margin = (self.variant.edge_margin_mm if self.variant.edge_margin_mm is not None
                  else self.suite.edge_margin_mm)
        return Recipe(
            id="bench", method=self.variant.method, acquisition=self.acquisition,
            threshold=threshold,
            masks=MaskSpec(edge_margin_mm=margin, exclude=tuple(self.family.exclude)),
            min_area_px=self.suite.min_area_px,
            teach=TeachSpec(reference=self.family.good, n_parts=self.family.teach_parts))

    # ------------------------------------------------------------------ one part
    async def acquire(self, scene: Scene, part_key: str, k: int,
                      noise: NoiseModel | None = None, part_scanner: dict | None = None,
                      ) -> tuple[Acquisition, Any]:
        if self.direct:
            key = (self.suite.seed, self.family_id, _stable_id(part_key), k)
            acquisition = self.acquisition
            if part_scanner:
                acquisition = self._acquisition(self.good, part_scanner)
            return self.acquirer.acquire(self.variant.method, scene, acquisition, key, noise)
        assert self.session is not None
        acq = await self.session.acquire(scene, self.recipe)
        return acq, self.session.truth()

    def process(self, acq: Acquisition) -> tuple[Processed, float]:
        t0 = time.perf_counter()
        processed = self.method.process(acq, self.taught, self.recipe)
        elapsed = time.perf_counter() - t0
        if self.variant.precision == "float64":
            processed, elapsed = self._float64(acq, processed, elapsed)
        return processed, elapsed

    def _float64(self, acq: Acquisition, processed: Processed, elapsed: float,
                 ) -> tuple[Processed, float]:
        # The station's deflection-map methods run the gradient on the raw counts (float32
        # work); the float64 variant swaps that kernel for one on float64 beam-power
        # fractions (the same score: the distances are homogeneous in their inputs) and
        # accounts its time in place of the method's kernel, both measured on this part.
        from pipeline.gradient import deflection_gradient

        counts = acq.data.get("deflection_map")
        if counts is None:
            raise ValueError(f"variant {self.variant.label!r}: precision float64 applies to "
                             "deflection-map methods only")
        scale = 1.0 / ((1 << int(acq.meta.get("bit_depth", 12))) - 1)
        t0 = time.perf_counter()
        distance = getattr(self.method, "distance")  # noqa: B009 - deflection-map methods
        deflection_gradient(counts, distance=distance)
        t_method = time.perf_counter() - t0
        t0 = time.perf_counter()
        score = deflection_gradient(counts.astype(np.float64) * scale,
                                    distance=distance)
        t64 = time.perf_counter() - t0
        processed.score = score
        return processed, max(elapsed - t_method, 0.0) + t64

    # ------------------------------------------------------------------ teach
    async def teach(self, progress: Progress = _quiet, *, scenes: Sequence[Scene] | None = None,
                    noise: NoiseModel | None = None) -> None:
        """The method's own teaching, then the threshold from the teach lot.

        ``scenes`` (default: the family's good parts ``0 .. teach_parts - 1``) and ``noise``
        (default: the suite's) give another teach lot, e.g. a perturbed one.
        """
        if scenes is None:
            scenes = [self.good.instance(k) for k in range(self.family.teach_parts)]
        if self.method.needs_teach:
            if self.session is None:
                raise ValueError(f"method {self.variant.method!r} teaches through the devices")
            self.taught = dict(await self.session.teach(self.recipe))
        else:
            self.taught = {}
        self.recipe = self._recipe(ThresholdSpec())
        scores, masks = [], []
        lot = TeachLot(self.recipe)
        for k, good in enumerate(scenes):
            progress(f"{self.family.name} · {self.variant.label} · teach part {k + 1}/"
                     f"{len(scenes)}")
            acq, _ = await self.acquire(good, "teach", k, noise)
            processed, _ = self.process(acq)
            pose = lot.add(processed)
            scores.append(processed.score.astype(np.float32))
            masks.append(inspectable_mask(processed.mask, processed.x_mm, processed.y_mm,
                                          self.recipe.masks, pose=pose,
                                          reach_px=processed.reach_px,
                                          close_gaps=processed.mask_gaps))
        # Every strategy gets the registration model (pose, wrong part, moved design
        # features); the per-pixel statistics are taught in the reference frame.
        registered = lot.taught() if lot.n >= 2 else {}
        self.taught.update({k: v for k, v in registered.items()
                            if k.startswith("reg_")})
        c = self.choice
        if c.strategy == "taught-max":
            peak = max(float(s[m].max()) if m.any() else 0.0
                       for s, m in zip(scores, masks, strict=True))
            spec = ThresholdSpec(strategy="fixed", value=c.margin * peak)
        elif c.strategy == "sigma":
            self.taught.update({k: v for k, v in registered.items()
                                if k.startswith("score_")})
            spec = ThresholdSpec(strategy="sigma", k=c.k, per_pixel=c.per_pixel,
                                 dilate_px=c.dilate_px)
        elif c.strategy == "mad":
            spec = ThresholdSpec(strategy="mad", k=c.k)
        else:
            spec = ThresholdSpec(strategy="fixed", value=c.value)
        self.recipe = self._recipe(spec)

    # ------------------------------------------------------------------ evaluate
    async def run_part(self, scene: Scene, part_key: str, k: int = 0, *,
                       noise: NoiseModel | None = None, roc: bool = False,
                       part_scanner: dict | None = None) -> PartOutcome:
        acq, render = await self.acquire(scene, part_key, k, noise, part_scanner)
        processed, elapsed = self.process(acq)
        decision = decide(processed, self.recipe, self.taught)
        score = np.asarray(processed.score, np.float32)
        valid = decision.mask if decision.mask is not None else processed.mask
        out = PartOutcome(part=part_key, verdict=decision.verdict, reason=decision.reason,
                          process_s=elapsed, n_detections=len(decision.defects),
                          max_score=float(score[valid].max()) if valid.any() else 0.0)
        truth = list(getattr(render, "truth", []) or [])
        local = [t for t in truth if t.kind not in GLOBAL_KINDS]
        if score.shape != (truth[0].mask.shape if truth else score.shape):
            raise ValueError(f"variant {self.variant.label!r}: score {score.shape} and truth "
                             f"{truth[0].mask.shape} differ in shape")
        labels = decision.labels if decision.labels is not None else np.zeros(score.shape, int)
        match = metrics.match_detections(labels, [t.mask for t in local], tolerance_px=1)
        # The CNR is a property of the score image: measured inside the true part (the
        # render's outline, less the edge margin and the design features), as the thesis
        # measures it on images with edges and design structures masked out — so a method
        # whose own part finder misjudges the outline still gets its image rated.
        # Detection, false detections and the verdict use the method's own mask.
        true_part = getattr(render, "object_mask", None)
        cnr_valid = valid if true_part is None else inspectable_mask(
            true_part, processed.x_mm, processed.y_mm, self.recipe.masks,
            pose=decision.placement, reach_px=processed.reach_px)
        cnrs = _cnrs(score, [t.mask for t in local], cnr_valid)
        for t, c, found in zip(local, cnrs, match.detected, strict=True):
            entry = {"name": t.name, "kind": t.kind, "cnr": c, "found": bool(found)}
            if found:  # the class of the detection that covers most of it (issue 24)
                entry.update(class_at(t.mask, labels, decision.defects))
            out.defects.append(entry)
        for t in truth:
            if t.kind in GLOBAL_KINDS:
                out.defects.append({"name": t.name, "kind": t.kind, "cnr": None,
                                    "found": decision.verdict == "NOK"})
        out.false_detections = match.false_detections if local else len(decision.defects)
        if roc and local:
            near = np.zeros(score.shape, bool)
            for t in local:
                near |= metrics.background_ring(t.mask, gap_px=0, width_px=2, min_pixels=2)
                near |= t.mask
            pos = np.zeros(score.shape, bool)
            for t in local:
                pos |= t.mask
            out.pos = score[pos & cnr_valid]
            out.neg = score[cnr_valid & ~near]
        return out


def _cnrs(score: np.ndarray, masks: list[np.ndarray], valid: np.ndarray) -> list[float | None]:
    out: list[float | None] = []
    for i, m in enumerate(masks):
        others = [x for j, x in enumerate(masks) if j != i]
        try:
            c = metrics.cnr_of_defects(score, [m, *others], valid_mask=valid)[0]
        except ValueError:  # no defect-free ring inside the part around this defect
            c = float("nan")
        out.append(None if not math.isfinite(c) else round(float(c), 3))
    return out


# ---------------------------------------------------------------------------- accuracy
def _summarise(variant: Variant, family: Family, lot: list[PartOutcome],
               parts: list[PartOutcome], times: list[float]) -> dict[str, Any]:
    defects = [d for p in parts for d in p.defects]
    local = [d for d in defects if d["cnr"] is not None or d["kind"] not in GLOBAL_KINDS]
    cnrs = [d["cnr"] for d in local if d["cnr"] is not None]
    found = [d["found"] for d in defects]
    return {
        "variant": variant.label, "method": variant.method, "family": family.name,
        "process_s_median": float(np.median(times)) if times else None,
        "process_s_min": float(np.min(times)) if times else None,
        "cnr_median": float(np.median(cnrs)) if cnrs else None,
        "rose_fraction": float(np.mean([c >= metrics.ROSE_CNR for c in cnrs])) if cnrs else None,
        "recall": float(np.mean(found)) if found else None,
        "false_detections_per_part": float(np.mean([p.false_detections for p in parts]))
        if parts else None,
        "false_reject_rate": float(np.mean([p.verdict == "NOK" for p in lot])) if lot else None,
        "lot_parts": len(lot),
        "lot_reasons": sorted({p.reason for p in lot if p.reason}),
        "parts": [{"part": p.part, "verdict": p.verdict, "reason": p.reason,
                   "process_s": p.process_s, "false_detections": p.false_detections,
                   "defects": p.defects} for p in parts],
    }


def roc_curve(pos: np.ndarray, neg: np.ndarray, points: int = 200) -> dict[str, Any]:
    """Pixel-level ROC of a score: true-positive against false-positive rate, and its AUC.

    Parameters
    ----------
    pos, neg : ndarray of shape (P,), (Q,)
        Scores of defect pixels and of defect-free pixels.
    points : int
        Number of thresholds (quantiles of all scores).

    Returns
    -------
    dict
        ``fpr`` and ``tpr`` lists (from threshold +inf down), ``auc`` (Mann–Whitney, ties ½).
    """
    pos = np.asarray(pos, np.float64).ravel()
    neg = np.asarray(neg, np.float64).ravel()
    if pos.size == 0 or neg.size == 0:
        raise ValueError(f"ROC needs defect and background pixels, got {pos.size} and {neg.size}")
    allv = np.concatenate([pos, neg])
    thr = np.unique(np.quantile(allv, np.linspace(0.0, 1.0, points)))[::-1]
    ps, ns = np.sort(pos), np.sort(neg)
    tpr = 1.0 - np.searchsorted(ps, thr, side="left") / ps.size
    fpr = 1.0 - np.searchsorted(ns, thr, side="left") / ns.size
    tpr = np.concatenate([[0.0], tpr, [1.0]])
    fpr = np.concatenate([[0.0], fpr, [1.0]])
    # AUC = P(score_pos > score_neg) + ½ P(equal), from ranks (exact, no curve sampling).
    ranks = _rank(allv)
    auc = (ranks[: pos.size].sum() - pos.size * (pos.size + 1) / 2) / (pos.size * neg.size)
    return {"fpr": fpr.round(5).tolist(), "tpr": tpr.round(5).tolist(), "auc": float(auc)}


def _rank(v: np.ndarray) -> np.ndarray:
    order = np.argsort(v, kind="mergesort")
    ranks = np.empty(v.size, np.float64)
    ranks[order] = np.arange(1, v.size + 1)
    sv = v[order]
    # Average ranks over ties.
    _, start, counts = np.unique(sv, return_index=True, return_counts=True)
    for s, c in zip(start[counts > 1], counts[counts > 1], strict=True):
        ranks[order[s:s + c]] = ranks[order[s:s + c]].mean()
    return ranks


async def run_variant(suite: Suite, family: Family, variant: Variant, acquirer: Acquirer,
                      *, acquire_mode: str = "direct", progress: Progress = _quiet,
                      ) -> dict[str, Any]:
    """Teach and evaluate one variant on one family: its row of the accuracy result."""
    method = get_method(variant.method)
    direct = acquire_mode == "direct" and variant.method in DIRECT_METHODS
    session = None if direct else DeviceSession(method, suite.noise, family.good_scene(),
                                                 seed=suite.seed)
    if session is not None:
        await session.__aenter__()
    try:
        runner = VariantRunner(suite, family, variant, acquirer, acquire_mode=acquire_mode,
                               session=session)
        await runner.teach(progress)
        lot: list[PartOutcome] = []
        good = runner.good
        for i in range(family.lot_parts):
            k = family.teach_parts + i
            progress(f"{family.name} · {variant.label} · lot part {i + 1}/{family.lot_parts}")
            lot.append(await runner.run_part(good.instance(k), "lot", k))
        parts: list[PartOutcome] = []
        for spec in family.parts:
            progress(f"{family.name} · {variant.label} · {spec.label}")
            parts.append(await runner.run_part(spec.load(), spec.label, 0, roc=True,
                                               part_scanner=spec.scanner))
        times = [p.process_s for p in lot + parts]
        row = _summarise(variant, family, lot, parts, times)
        pos = [p.pos for p in parts if p.pos is not None and p.pos.size]
        neg = [p.neg for p in parts if p.neg is not None and p.neg.size]
        row["roc"] = roc_curve(np.concatenate(pos), np.concatenate(neg), suite.roc_points) \
            if pos and neg else None
        row["acquired"] = "direct" if direct else "devices"
        return row
    finally:
        if session is not None:
            await session.__aexit__(None, None, None)


async def run_accuracy_async(suite: Suite, *, acquire_mode: str = "direct",
                             progress: Progress = _quiet) -> dict[str, Any]:
    """The accuracy-against-speed results of ``suite`` as one JSON-ready dict."""
    acquirer = Acquirer(suite.noise)
    known = set(method_names())
    rows: list[dict[str, Any]] = []
    missing: list[dict[str, str]] = []
    t0 = time.perf_counter()
    for family in suite.families:
        for variant in suite.variants_for(family.name):
            if variant.method not in known:
                missing.append({"variant": variant.label, "method": variant.method,
                                "family": family.name,
                                "why": "method not registered in station.inspection.methods"})
                continue
            try:
                row = await run_variant(suite, family, variant, acquirer,
                                        acquire_mode=acquire_mode, progress=progress)
            except (ValueError, NotImplementedError, StationError) as exc:
                # e.g. the bench cannot simulate a device the method needs: report, go on
                missing.append({"variant": variant.label, "method": variant.method,
                                "family": family.name, "why": str(exc)})
                progress(f"{family.name} · {variant.label} · unavailable: {exc}")
                continue
            rows.append(row)
    out = {
        "suite": suite.name, "description": suite.description, "seed": suite.seed,
        "noise_model": suite.noise.describe(), "acquire_mode": acquire_mode,
        "rows": rows, "missing": missing, "wall_s": time.perf_counter() - t0,
        "render_s": acquirer.render_s,
    }
    return out


def run_accuracy(suite: Suite, **kwargs: Any) -> dict[str, Any]:
    """Blocking :func:`run_accuracy_async`."""
    return asyncio.run(run_accuracy_async(suite, **kwargs))

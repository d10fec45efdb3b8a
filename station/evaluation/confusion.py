"""``station bench confusion``: the defects' ground-truth kinds against the classes given.

For every family of a suite (default: the quick suite's lens, gob, headlamp and door glass)
and every chosen variant (default ``CMD`` and ``PSD``: the deflection-map and the PSD
method families of the scanner) the variant is taught as in the accuracy bench
(:class:`station.evaluation.runner.VariantRunner`, the same seeded renders and noise), then
each defective part is inspected and each ground-truth defect is matched to the detection
that covers most of it (:func:`station.inspection.lens.class_at`); its ``class`` is tabulated
against the defect's kind, read from the scene's defect definition: ``bubble``, ``opaque
absorber`` / ``grey absorber`` (``absorber`` without / with ``absorption_per_mm``),
``scratch``, ``surface cut``. A defect not detected counts in the ``missed`` column, apart
from the class recall (the class of a defect the method did not find is not a class error).

Design choice: the recipe is the bench's, with lens metrology on for a lens family — as the
shipped lens recipes have it (``config/recipes/lens-*.yaml``): the classes' ``misdirected``
and ``bent_share`` signatures are measured against the fitted lens field, which a part
without a lens recipe does not have — so the matrix is what the station would give.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Sequence
from typing import Any

from sim.scene import Scene
from station.evaluation.acquire import Acquirer
from station.evaluation.runner import Progress, VariantRunner, _quiet
from station.evaluation.suite import Suite
from station.inspection.recipes import Recipe, ThresholdSpec
from station.inspection.specs import OpticsSpec

__all__ = ["EXPECTED", "KINDS", "PREDICTED", "markdown", "matrix", "run_confusion",
           "truth_kind"]

#: Ground-truth kinds (rows) and the class each should get.
EXPECTED = {"bubble": "bubble", "opaque absorber": "inclusion", "grey absorber": "inclusion",
            "scratch": "scratch", "surface cut": "shape"}
KINDS = tuple(EXPECTED)
#: Columns: the classes, then the defects not detected at all.
PREDICTED = ("bubble", "inclusion", "scratch", "shape", "unknown", "missed")
DEFAULT_FAMILIES = ("lens", "gob", "headlamp", "door")
DEFAULT_VARIANTS = ("CMD", "PSD")
TARGET_RECALL = 0.9


def truth_kind(scene: Scene, name: str, kind: str) -> str:
    """The row of defect ``name`` of ``scene`` (its scene definition says opaque or grey)."""
    if kind == "absorber":
        for d, n in zip(scene.defects, scene.defect_names(), strict=True):
            if n == name:
                grey = getattr(d, "absorption_per_mm", None) is not None
                return "grey absorber" if grey else "opaque absorber"
        return "opaque absorber"
    return {"surface_cut": "surface cut"}.get(kind, kind)


class _ClassRunner(VariantRunner):
    """The bench's variant runner with lens metrology on (a lens family's recipes)."""

    optics = False

    def _recipe(self, threshold: ThresholdSpec) -> Recipe:
        recipe = super()._recipe(threshold)
        if self.optics:
            return recipe.model_copy(update={"optics": OpticsSpec(enabled=True)})
        return recipe


async def run_confusion_async(suite: Suite, *, variants: Sequence[str] = DEFAULT_VARIANTS,
                              families: Sequence[str] = DEFAULT_FAMILIES,
                              progress: Progress = _quiet) -> dict[str, Any]:
    """Per ground-truth defect of the chosen families: its kind, whether found, its class
    and signature, per variant (JSON-ready)."""
    acquirer = Acquirer(suite.noise)
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    chosen = [f for f in suite.families if f.name in families]
    for family in chosen:
        for variant in suite.variants_for(family.name):
            if variant.label not in variants:
                continue
            runner = _ClassRunner(suite, family, variant, acquirer)
            runner.optics = runner.good.object.kind == "lens"
            runner.recipe = runner._recipe(ThresholdSpec())
            await runner.teach(progress)
            for spec in family.parts:
                progress(f"{family.name} · {variant.label} · {spec.label}")
                scene = spec.load()
                out = await runner.run_part(scene, spec.label, 0, part_scanner=spec.scanner)
                for d in out.defects:
                    if d["kind"] == "ior_shift":
                        continue  # a global change, not a local defect with a class
                    rows.append({"family": family.name, "variant": variant.label,
                                 "part": spec.label, "name": d["name"],
                                 "kind": truth_kind(scene, d["name"], d["kind"]),
                                 "found": d["found"], "class": d.get("class"),
                                 "signature": d.get("signature")})
    return {"suite": suite.name, "variants": list(variants), "families": [f.name for f in chosen],
            "rows": rows, "wall_s": round(time.perf_counter() - t0, 1)}


def run_confusion(suite: Suite, **kwargs: Any) -> dict[str, Any]:
    """Blocking :func:`run_confusion_async`."""
    return asyncio.run(run_confusion_async(suite, **kwargs))


def matrix(rows: Sequence[dict[str, Any]], variant: str) -> dict[str, dict[str, int]]:
    """``{kind: {class or "missed": count}}`` of one variant's rows."""
    out = {k: dict.fromkeys(PREDICTED, 0) for k in KINDS}
    for r in rows:
        if r["variant"] != variant:
            continue
        col = (r["class"] or "unknown") if r["found"] else "missed"
        out.setdefault(r["kind"], dict.fromkeys(PREDICTED, 0))[col] += 1
    return out


def recall(counts: dict[str, int], kind: str) -> tuple[int, int]:
    """(classed right, detected) of one row."""
    found = sum(v for k, v in counts.items() if k != "missed")
    return counts.get(EXPECTED.get(kind, ""), 0), found


def markdown(res: dict[str, Any]) -> str:
    """One matrix per variant with the class recall per row and the defects' signatures."""
    lines: list[str] = []
    for variant in res["variants"]:
        m = matrix(res["rows"], variant)
        lines += [f"**{variant}** (families: {', '.join(res['families'])})", "",
                  "| truth \\ class | " + " | ".join(PREDICTED) + " | class recall |",
                  "|---|" + "---:|" * (len(PREDICTED) + 1)]
        for kind, counts in m.items():
            right, found = recall(counts, kind)
            rate = f"{right}/{found} = {100 * right / found:.0f} %" if found else "–"
            lines.append(f"| {kind} | " + " | ".join(str(counts[c]) for c in PREDICTED)
                         + f" | {rate} |")
        lines.append("")
        lines += ["| family | part | defect | truth | class | signature |",
                  "|---|---|---|---|---|---|"]
        for r in res["rows"]:
            if r["variant"] != variant:
                continue
            sig = ", ".join(f"{k} {v}" for k, v in (r["signature"] or {}).items())
            cls = (r["class"] or "unknown") if r["found"] else "(missed)"
            lines.append(f"| {r['family']} | {r['part']} | {r['name']} | {r['kind']} | {cls} "
                         f"| {sig} |")
        lines.append("")
    return "\n".join(lines)

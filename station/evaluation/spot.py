"""Does the scanner's detector spot change a scene's result? The measurement behind each
scene's ``scanner.detector_spot_bins`` default (issue 11 item 3).

The detector spot (``sim.render_scanner(detector_spot_bins=σ)``: soft binning, each ray's
power spread over the bins as a Gaussian of σ in bins) is modelled only where it matters
— "model no more than a scene needs, but no less". For every family of a suite this runs
the suite's accuracy evaluation twice on the same seeded parts and noise, once with hard
binning and once with every scene of the family (its good lot and its defective parts)
given the spot, and reports per variant the change of recall, false rejects, false
detections and the defects' CNRs. A family's scenes get the spot by default when any of
these changes beyond the run's own noise (:func:`changed`).

Design choice: the spot is set on the scenes (``scanner.detector_spot_bins``, it is a
property of the detector, not of a recipe), so the spot run is the ordinary accuracy run
of a derived suite — what is compared is exactly what the station evaluates.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

from station.evaluation.runner import Progress, _quiet, run_accuracy_async
from station.evaluation.suite import Suite, load_suite

__all__ = ["DEFAULT_SPOT_BINS", "changed", "markdown", "run_spot_effect", "with_spot"]

#: The spot measured: σ of half a bin (a spot about one bin wide at its 1/e² diameter).
DEFAULT_SPOT_BINS = 0.5
#: A CNR change below this share is the run's own noise, not the spot.
CNR_TOLERANCE = 0.05


def with_spot(suite: Suite, spot_bins: float, *, families: tuple[str, ...] | None = None,
              variants: tuple[str, ...] | None = None) -> Suite:
    """``suite`` with every scene of ``families`` given the detector spot, and only
    ``variants`` (labels; default: all) — ``spot_bins`` 0 keeps the scenes as they are."""
    if not spot_bins >= 0:
        raise ValueError(f"detector spot σ must be >= 0 bins, got {spot_bins!r}")
    doc = suite.model_dump(mode="json")
    spot = {"detector_spot_bins": float(spot_bins)}
    fams = []
    for f in doc["families"]:
        if families is not None and f["name"] not in families:
            continue
        if spot_bins > 0:
            f["good_changes"] = {**f["good_changes"],
                                 "scanner": {**f["good_changes"].get("scanner", {}), **spot}}
            parts = []
            for p in f["parts"]:
                if p.get("scene"):
                    p = {**p, "base": p["scene"], "scene": None, "name": p["scene"]}
                ch = dict(p.get("changes") or {})
                ch["scanner"] = {**ch.get("scanner", {}), **spot}
                parts.append({**p, "changes": ch})
            f["parts"] = parts
        fams.append(f)
    doc["families"] = fams
    kept = {f["name"] for f in fams}
    out = []
    for v in doc["variants"]:
        if variants is not None and v["label"] not in variants:
            continue
        if v.get("families"):
            v = {**v, "families": [f for f in v["families"] if f in kept]}
            if not v["families"]:
                continue
        out.append(v)
    doc["variants"] = out
    doc["stability_variants"] = []
    doc["sweeps"] = []
    return Suite.model_validate(doc)


def run_spot_effect(suite_name: str = "quick", *, spot_bins: float = DEFAULT_SPOT_BINS,
                    families: tuple[str, ...] | None = None,
                    variants: tuple[str, ...] = ("CMD", "CMD k·σ per pixel", "EMD", "PSD"),
                    progress: Progress = _quiet) -> dict[str, Any]:
    """Accuracy rows without and with the spot, per family and variant (JSON-ready)."""
    suite = load_suite(suite_name)
    t0 = time.perf_counter()
    runs = {}
    for label, s in (("hard", 0.0), ("spot", spot_bins)):
        derived = with_spot(suite, s, families=families, variants=variants)
        def tagged(text: str, label: str = label) -> None:
            progress(f"{label} · {text}")

        res = asyncio.run(run_accuracy_async(derived, progress=tagged))
        runs[label] = {(r["family"], r["variant"]): r for r in res["rows"]}
    rows = []
    for key, hard in runs["hard"].items():
        soft = runs["spot"].get(key)
        if soft is None:
            continue
        rows.append({"family": key[0], "variant": key[1], "hard": _brief(hard),
                     "spot": _brief(soft), "changed": changed(hard, soft)})
    return {"suite": suite.name, "spot_bins": spot_bins, "rows": rows,
            "wall_s": time.perf_counter() - t0}


def _brief(row: dict[str, Any]) -> dict[str, Any]:
    cnrs = {d["name"]: d["cnr"] for p in row["parts"] for d in p["defects"]}
    return {"recall": row["recall"], "false_reject_rate": row["false_reject_rate"],
            "false_detections_per_part": row["false_detections_per_part"],
            "cnr_median": row["cnr_median"], "cnr": cnrs}


def changed(hard: dict[str, Any], soft: dict[str, Any]) -> list[str]:
    """What the spot changed (empty: nothing beyond the noise): recall, false rejects,
    false detections, or a defect's CNR by more than :data:`CNR_TOLERANCE`."""
    a, b = _brief(hard) if "parts" in hard else hard, _brief(soft) if "parts" in soft else soft
    out = [k for k in ("recall", "false_reject_rate", "false_detections_per_part")
           if a[k] != b[k]]
    for name, c in a["cnr"].items():
        d = b["cnr"].get(name)
        if (c is None) != (d is None) or (c is not None and d is not None and abs(d - c) >
                                          CNR_TOLERANCE * max(abs(c), 1e-9)):
            out.append(f"cnr {name}")
    return out


def _f(v: float | None, fmt: str) -> str:
    return "–" if v is None else format(v, fmt)


_NAMES = {"recall": "recall", "false_reject_rate": "false rejects",
          "false_detections_per_part": "false detections"}


def _said(changes: list[str], n_defects: int) -> str:
    words = [_NAMES[c] for c in changes if c in _NAMES]
    cnrs = sum(c.startswith("cnr ") for c in changes)
    if cnrs:
        words.append(f"CNR of {cnrs}/{n_defects} defects")
    return ", ".join(words) or "no"


def markdown(res: dict[str, Any]) -> str:
    """One row per family and variant: hard binning → spot."""
    lines = [f"Detector spot σ = {res['spot_bins']:g} bins against hard binning "
             f"(suite `{res['suite']}`, the same seeded parts and noise):", "",
             "| family | method | recall | false rejects | false det./part | median CNR | "
             "changed |", "|---|---|---:|---:|---:|---:|---|"]
    for r in res["rows"]:
        h, s = r["hard"], r["spot"]
        lines.append(
            f"| {r['family']} | {r['variant']} | {_f(h['recall'], '.0%')} → "
            f"{_f(s['recall'], '.0%')} | {_f(h['false_reject_rate'], '.0%')} → "
            f"{_f(s['false_reject_rate'], '.0%')} | "
            f"{_f(h['false_detections_per_part'], '.2f')} → "
            f"{_f(s['false_detections_per_part'], '.2f')} | {_f(h['cnr_median'], '.1f')} → "
            f"{_f(s['cnr_median'], '.1f')} | {_said(r['changed'], len(h['cnr']))} |")
    return "\n".join(lines) + "\n"

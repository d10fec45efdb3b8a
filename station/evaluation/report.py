"""Markdown and JSON reports of the accuracy, stability and thesis comparisons.

Design choice: the report is built from the JSON-ready result dicts only, so a
report can be regenerated from a saved ``accuracy.json`` / ``stability.json``
without rerunning anything, and the tables in ``docs/benchmarks.md`` are exactly
these functions' output.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from pipeline.metrics import ROSE_CNR
from station.evaluation.suite import sweep_label
from station.evaluation.thesis import compare

__all__ = ["accuracy_markdown", "stability_markdown", "thesis_markdown", "write_json"]


def _f(x: float | None, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{digits}f}"


def _cnr(x: float | None) -> str:
    if x is None:
        return "–"
    text = f"{x:.1f}" if x < 1000 else f"{x:.3g}"
    return f"**{text}**" if x >= ROSE_CNR else text


def _ms(x: float | None) -> str:
    if x is None:
        return "–"
    return f"{x * 1e3:.2f}" if x < 0.1 else f"{x * 1e3:.0f}"


def _range(values: list[float]) -> str:
    return f"{min(values):g}–{max(values):g}" if values else ""


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.0f} %"


def accuracy_markdown(acc: dict[str, Any]) -> str:
    """The accuracy-against-speed tables: one summary table and one per-defect table per family."""
    direct = sorted({r["variant"] for r in acc["rows"] if r.get("acquired") == "direct"})
    devices = sorted({r["variant"] for r in acc["rows"] if r.get("acquired") == "devices"})
    how = []
    if direct:
        how.append("scanner and PSD methods directly from the renders with the simulated "
                   "devices' own noise function (bit-identical to a scan through the "
                   "ScannerSimulator, tested)")
    if devices:
        how.append(", ".join(devices) + " through their own teach/acquire against the "
                   "simulated devices (sim.devices, with their noise models)")
    lines = [f"Suite `{acc['suite']}` ({acc.get('description', '')}). Acquisition: "
             + "; ".join(how or ["none"]) + f". Noise model: {acc['noise_model']}.", "",
             f"CNR in **bold** meets the Rose criterion (≥ {ROSE_CNR:g}). Processing = "
             "wall time of the method's `process` per part, best and median over the family's "
             "parts (acquisition, decide and metrics excluded; on a shared machine the best "
             "is the cleaner figure). False rejects: NOK verdicts on the lot's defect-free "
             "parts.", ""]
    families = list(dict.fromkeys(r["family"] for r in acc["rows"]))
    for fam in families:
        rows = [r for r in acc["rows"] if r["family"] == fam]
        lot = rows[0]["lot_parts"] if rows else 0
        lines += [f"**Family `{fam}`** (lot of {lot} defect-free parts)", "",
                  "| method | processing ms best / median | median CNR | defects ≥ Rose | recall | "
                  "false det./part | false rejects | pixel AUC |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|"]
        for r in rows:
            auc = r["roc"]["auc"] if r.get("roc") else None
            lines.append(
                f"| {r['variant']} | {_ms(r['process_s_min'])} / {_ms(r['process_s_median'])} | "
                f"{_cnr(r['cnr_median'])} | "
                f"{_pct(r['rose_fraction'])} | {_pct(r['recall'])} | "
                f"{_f(r['false_detections_per_part'])} | {_pct(r['false_reject_rate'])} | "
                f"{_f(auc, 3)} |")
        lines.append("")
        defects = []
        for p in rows[0]["parts"] if rows else []:
            for d in p["defects"]:
                defects.append((p["part"], d["name"], d["kind"]))
        if defects:
            # One row per method, one column per defect: tables stay readable with many methods.
            lines += ["| CNR per defect | " + " | ".join(f"{name} ({kind})"
                                                   for _, name, kind in defects) + " |",
                      "|---|" + "---:|" * len(defects)]
            for r in rows:
                cells = []
                for part, name, kind in defects:
                    d = next((d for p in r["parts"] if p["part"] == part
                              for d in p["defects"] if d["name"] == name), None)
                    if d is None:
                        cells.append("–")
                    elif d["cnr"] is None and kind in ("ior_shift",):
                        cells.append("NOK" if d["found"] else "OK (missed)")
                    elif d["cnr"] is None:
                        cells.append("n/a" + ("" if d["found"] else " ✗"))
                    else:
                        cells.append(_cnr(d["cnr"]) + ("" if d["found"] else " ✗"))
                lines.append(f"| {r['variant']} | " + " | ".join(cells) + " |")
            parts = ", ".join(dict.fromkeys(f"`{p}`" for p, _, _ in defects))
            lines += ["", f"Parts: {parts}."]
            lines += ["", "✗: not detected by the decide step; n/a: no defect-free ring "
                      "inside the judged area around it. A whole-part defect (`ior_shift`) has "
                      "no CNR: NOK = rejected, OK (missed) = passed.", ""]
    if acc.get("missing"):
        lines += ["Not evaluated:", ""]
        seen = set()
        for m in acc["missing"]:
            if (m["variant"], m["why"]) in seen:
                continue
            seen.add((m["variant"], m["why"]))
            lines.append(f"- {m['variant']} (`{m['method']}`): {m['why']}")
        lines.append("")
    return "\n".join(lines)


def thesis_markdown(acc: dict[str, Any]) -> str:
    """The thesis's CNR tables with ours beside them and the orderings compared."""
    lines = ["Thesis CNR / ours. Our absolute CNRs follow from the simulated devices' noise "
             f"model ({acc['noise_model']}); the thesis's from real sensors or Mitsuba "
             "rendering noise, so compare the orderings. *pairs* = method pairs ordered as in "
             "the thesis.", ""]
    total_agree = total_pairs = all_agree = all_pairs = 0
    reasons: dict[str, str] = {}
    for t in compare(acc):
        methods = list(t["regions"][0]["thesis"])
        lines += [f"**{t['key']}** — {t['part']}, {t['where']}"
                  + (f"; {t['note']}" if t["note"] else ""), "",
                  "| region (our defect) | " + " | ".join(methods)
                  + " | pairs | best (thesis / ours) |",
                  "|---|" + "---:|" * len(methods) + "---:|---|"]
        for r in t["regions"]:
            cells = []
            for m in methods:
                cell = f"{r['thesis'][m]:.2f} / {_cnr(r['ours'][m])}"
                why = r.get("noncomparable", {}).get(m)
                if why:
                    mark = reasons.setdefault(why, f"n/c{len(reasons) + 1}")
                    cell += f" ({mark})"
                cells.append(cell)
            pairs = f"{r['pairs_agree']}/{r['pairs']}" if r["pairs"] else "–"
            total_agree += r["pairs_agree"]
            total_pairs += r["pairs"]
            all_agree += r.get("pairs_all_agree", r["pairs_agree"])
            all_pairs += r.get("pairs_all", r["pairs"])
            lines.append(f"| {r['region']} ({r['defect'] or '–'}) | " + " | ".join(cells)
                         + f" | {pairs} | {r['best_thesis']} / {r['best_ours'] or '–'} |")
        lines.append("")
    if reasons:
        lines += ["Non-comparable cells (their pairs are not counted): "
                  + "; ".join(f"({mark}) {why}" for why, mark in reasons.items()) + ".", ""]
    if total_pairs or all_pairs:
        lines += [f"Orderings: {total_agree} of {total_pairs} comparable method pairs as in "
                  f"the thesis (counted over every cell with a number, non-comparable ones "
                  f"included: {all_agree} of {all_pairs}).", ""]
    return "\n".join(lines)


def stability_markdown(stab: dict[str, Any]) -> str:
    """One table per sweep: false-reject rate and median CNR per value, and the breakdown."""
    lines = [f"Suite `{stab['suite']}`; noise model: {stab['noise_model']}. Breakdown: "
             f"{stab['breakdown_rule']}. Cells: false-reject rate · median CNR of the part's "
             "defects (for `ior_rel` the rate is the *reject* rate: rejecting is right).", ""]
    sweeps = [sw for sw in stab["sweeps"] if sw["curves"]]
    variants = list(dict.fromkeys(c["variant"] for sw in sweeps for c in sw["curves"]))
    if sweeps:
        # Summary first: where each method breaks, one column per perturbation.
        lines += ["**Breakdown points** (first value that breaks the method; – none in the "
                  "range — a method that reveals nothing at nominal cannot lose it, so read "
                  "this with the accuracy table; for `ior_rel` the value from which it "
                  "rejects)", "",
                  "| method | " + " | ".join(
                      (f"{sw['family']} · " if len({w['family'] for w in sweeps}) > 1 else "")
                      + f"{sweep_label(sw)} ({_range(sw['values'])})" for sw in sweeps) + " |",
                  "|---|" + "---:|" * len(sweeps)]
        for v in variants:
            cells = []
            for sw in sweeps:
                c = next((c for c in sw["curves"] if c["variant"] == v), None)
                if c is None:
                    cells.append("n/a")
                elif sw["parameter"] == "ior_rel":
                    first = next((p["value"] for p in c["points"]
                                  if p["reject_rate"] > 0.5), None)
                    cells.append("blind" if first is None else f"rejects from {first:g}")
                else:
                    cells.append(f"{c['breakdown']['value']:g}" if c["breakdown"] else "–")
            lines.append(f"| {v} | " + " | ".join(cells) + " |")
        lines.append("")
    for sw in stab["sweeps"]:
        if not sw["curves"]:
            continue
        vals = sw["values"]
        lines += [f"**{sweep_label(sw)}** (family `{sw['family']}`, part `{sw['part']}`"
                  + ("; the recipe prepared again on each value's good parts" if
                     sw.get("reteach") else "") + ")", "",
                  "| method | " + " | ".join(f"{v:g}" for v in vals) + " | breakdown at |",
                  "|---|" + "---:|" * len(vals) + "---|"]
        for c in sw["curves"]:
            cells = [f"{_pct(p['reject_rate'])} · {_cnr(p['cnr_median'])}" for p in c["points"]]
            b = c["breakdown"]
            lines.append(f"| {c['variant']} | " + " | ".join(cells) + " | "
                         + (f"{b['value']:g} ({b['why']})" if b else "none in range") + " |")
        lines.append("")
    if stab.get("missing"):
        lines += ["Not swept:", ""]
        lines += [f"- {m['variant']} (`{m['method']}`): {m['why']}" for m in stab["missing"]]
        lines.append("")
    return "\n".join(lines)


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items() if not k.startswith("_")}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(path: Path, data: dict[str, Any]) -> None:
    path.write_text(json.dumps(_clean(data), indent=1, ensure_ascii=False))

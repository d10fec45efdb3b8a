"""PNG charts of the evaluation with matplotlib's Agg backend (no display needed).

* :func:`accuracy_speed`: median CNR and recall against the cycle time per part
  (modelled acquisition + processing, :mod:`station.evaluation.cycle`), log time axis,
  the Rose criterion as a line, the Pareto front drawn and labelled;
* :func:`roc`: pixel-level ROC curves from the score images, per family;
* :func:`stability`: per sweep the false-reject rate (and the median CNR on a
  second axis) against the perturbation, the breakdown point marked.

Design choice: one figure per chart, small (≤ 120 dpi, a few hundred KB), so a chart
can be committed under ``docs/img/`` and shown by the README and the dashboard.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt

from pipeline.metrics import ROSE_CNR
from station.evaluation.suite import sweep_label

__all__ = ["accuracy_speed", "pareto_front", "roc", "stability"]

_MARKERS = "osD^v<>pPXh*"


_COLOURS = {"cmd": "C0", "emd": "C1", "euclidean": "C2", "psd": "C3", "brightfield": "C4",
            "collimated": "C5", "schlieren-cmd": "C6", "inverse-lf": "C7", "ltm-count": "C8",
            "ltm-width": "C9"}


def _family_of(method: str) -> str:
    return _COLOURS.get(method, "k")


def pareto_front(points: list[tuple[float, float, str]]) -> list[tuple[float, float, str]]:
    """The points no other point beats: none both faster (smaller x) and better (larger y).

    ``points`` are ``(cycle, accuracy, label)``; the front comes sorted by cycle.
    """
    front: list[tuple[float, float, str]] = []
    for p in sorted(points, key=lambda p: (p[0], -p[1])):
        if not front or p[1] > front[-1][1]:
            front.append(p)
    return front


def accuracy_speed(acc: dict[str, Any], path: Path, *, family: str | None = None,
                   dpi: int = 100) -> Path:
    """CNR and recall against the cycle time per part (log axis) for one family (default:
    first); the Pareto front (shortest cycle for its accuracy) drawn and labelled.

    The cycle is ``cycle_s`` of the row (modelled acquisition + best processing time,
    :func:`station.evaluation.cycle.annotate`); rows without it fall back to processing
    time, and the axis says so.
    """
    rows = [r for r in acc["rows"] if r.get("process_s_min")]
    family = family or (rows[0]["family"] if rows else "")
    rows = [r for r in rows if r["family"] == family]
    cycle = all(r.get("cycle_s") for r in rows) and bool(rows)
    fig, axes = plt.subplots(1, 2, figsize=(12.5, 4.6))
    pts: list[list[tuple[float, float, str]]] = [[], []]
    for i, r in enumerate(rows):
        t = (r["cycle_s"] if cycle else r["process_s_min"]) * 1e3
        kw = {"marker": _MARKERS[i % len(_MARKERS)], "color": _family_of(r["method"]),
              "linestyle": "none", "markersize": 8, "label": r["variant"]}
        if r["cnr_median"] is not None:
            y = max(r["cnr_median"], 1e-2)
            axes[0].plot([t], [y], **kw)
            pts[0].append((t, y, r["variant"]))
        if r["recall"] is not None:
            axes[1].plot([t], [100 * r["recall"]], **kw)
            pts[1].append((t, 100 * r["recall"], r["variant"]))
    for ax, p in zip(axes, pts, strict=True):
        front = pareto_front(p)
        if len(front) > 1:
            ax.step([f[0] for f in front], [f[1] for f in front], where="post",
                    color="black", linewidth=1, alpha=0.5, linestyle="-", zorder=0)
        for x, y, label in front:
            ax.annotate(label, (x, y), textcoords="offset points", xytext=(5, 4), fontsize=7)
    axes[0].axhline(ROSE_CNR, color="grey", linestyle="--", linewidth=1)
    axes[0].text(axes[0].get_xlim()[0], ROSE_CNR * 1.08, " Rose criterion", color="grey",
                 fontsize=8)
    axes[0].set_yscale("log")
    axes[0].set_ylabel("median CNR of the defects (Eq. 6.19)")
    axes[1].set_ylabel("recall of ground-truth defects [%]")
    axes[1].set_ylim(-5, 105)
    xlabel = ("cycle per part: modelled acquisition + best processing [ms] (log)" if cycle
              else "processing time per part, best of the parts [ms] (log)")
    for ax in axes:
        ax.set_xscale("log")
        ax.set_xlabel(xlabel, fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    handles, labels = axes[1].get_legend_handles_labels()
    if not handles:
        handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="center right", frameon=False)
    what = "cycle time" if cycle else "processing time"
    fig.suptitle(f"Accuracy against {what} — family '{family}' ({acc['suite']} suite); "
                 "line: Pareto front (labelled)", fontsize=11)
    fig.tight_layout(rect=(0, 0, 0.84, 1))
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def roc(acc: dict[str, Any], path: Path, *, family: str | None = None, dpi: int = 100) -> Path:
    """Pixel-level ROC curves (defect pixels vs defect-free inspectable pixels)."""
    rows = [r for r in acc["rows"] if r.get("roc")]
    family = family or (rows[0]["family"] if rows else "")
    rows = [r for r in rows if r["family"] == family]
    fig, ax = plt.subplots(figsize=(5.5, 5))
    for i, r in enumerate(rows):
        c = r["roc"]
        ax.plot(c["fpr"], c["tpr"], color=f"C{i % 10}", linewidth=1.4,
                linestyle="-" if i < 10 else "--", label=f"{r['variant']} (AUC {c['auc']:.3f})")
    ax.plot([0, 1], [0, 1], color="grey", linewidth=0.8, linestyle=":")
    ax.set_xscale("symlog", linthresh=1e-3)
    ax.set_xlim(0, 1)
    ax.set_xlabel("false-positive rate (defect-free pixels)")
    ax.set_ylabel("true-positive rate (defect pixels)")
    ax.set_title(f"ROC from the score images — family '{family}'")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def stability(stab: dict[str, Any], path: Path, *, dpi: int = 90) -> Path:
    """False-reject rate and median CNR against each perturbation; breakdown marked ×."""
    sweeps = [s for s in stab["sweeps"] if s["curves"]]
    n = max(len(sweeps), 1)
    cols = min(4, n)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    for ax, sw in zip(axes.flat, sweeps, strict=False):
        ax2 = ax.twinx()
        for i, c in enumerate(sw["curves"]):
            xs = [p["value"] for p in c["points"]]
            color = f"C{i % 10}"
            ax.plot(xs, [100 * p["reject_rate"] for p in c["points"]], color=color,
                    marker="o", label=c["variant"])
            ax2.plot(xs, [p["cnr_median"] if p["cnr_median"] is not None else float("nan")
                          for p in c["points"]], color=color, linestyle="--", alpha=0.6)
            b = c["breakdown"]
            if b is not None:
                ax.axvline(b["value"], color=color, linestyle=":", alpha=0.8)
                p = next(p for p in c["points"] if p["value"] == b["value"])
                ax.plot([b["value"]], [100 * p["reject_rate"]], marker="X", color=color,
                        markersize=12, markeredgecolor="black")
        ax2.axhline(ROSE_CNR, color="grey", linewidth=0.8, linestyle="--")
        ax2.set_yscale("log")
        ax2.set_ylabel("median CNR (dashed)", fontsize=8)
        ax.set_ylim(-5, 105)
        label = "reject rate [%]" if sw["parameter"] == "ior_rel" else "false rejects [%]"
        ax.set_ylabel(label + " (solid)", fontsize=8)
        ax.set_xlabel(sw["parameter"])
        ax.set_title(f"{sweep_label(sw)} ({sw['part']})", fontsize=9)
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(sweeps):]:
        ax.axis("off")
    if sweeps:
        axes.flat[0].legend(fontsize=7, loc="upper left")
    fig.suptitle("Stability: where each method breaks (× = breakdown point)")
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path

"""``station bench accuracy|stability``: run a suite, write JSON, Markdown and PNG charts.

::

    station bench accuracy  [--suite quick|full|PATH] [--out DIR] [--acquire direct|devices] [-q]
    station bench stability [--suite quick|full|PATH] [--out DIR] [-q]
    station bench limit     [--full] [--out DIR] [-q]
    station bench rates     [--parts N] [--out DIR] [-q]
    station bench current   [--from DIR] [--commit REV]
    station bench confusion [--suite quick|full|PATH] [--variants CMD,PSD] [--out DIR] [-q]
        accuracy, stability, limit: [--scheduler tcp://HOST:8786 | --workers N | --serial]
        [--unit-timeout-s S]

The accuracy, stability and detection-limit work units run on Dask
(:mod:`station.evaluation.engine`): a LocalCluster of ``--workers`` processes unless
``--scheduler`` (or ``STATION_DASK_SCHEDULER``) names a cluster; ``--serial`` runs them in
this process instead, without timeouts (``make bench`` runs the quick detection-limit
sweep serially).

Outputs go to ``bench/out/`` by default: ``accuracy.json``, ``accuracy.md`` (with the
thesis's tables side by side; after the shipped ``quick``/``full`` suites also the
image-fusion bench of thesis 6.3.4: ``fusion_accuracy.json``, ``fusion_stability.json``),
``accuracy_speed.png`` (one per family), ``roc.png``; ``stability.json``, ``stability.md``,
``stability.png``; ``detection_limit.json``, ``detection_limit.md``,
``detection_limit_scanner.png``, ``detection_limit_camera.png``,
``detection_limit_placement.png``; ``rates.json``, ``rates.md`` (expected against measured
false rejects, :mod:`station.evaluation.rates`); ``confusion.json``, ``confusion.md``
(ground-truth defect kinds against classes, :mod:`.confusion`, serial). Progress goes
to stderr, the Markdown report to stdout. ``current`` rewrites the Current section of
``docs/benchmarks.md`` and its charts in ``docs/img/`` from a saved ``accuracy.json``
(:mod:`station.evaluation.current`; ``make bench`` does it after its accuracy run).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from station.evaluation import charts, cycle, report
from station.evaluation.runner import Progress, run_accuracy, stderr_progress
from station.evaluation.stability import run_stability
from station.evaluation.suite import load_suite

__all__ = ["DEFAULT_OUT", "accuracy", "detection_limit", "main", "stability"]

DEFAULT_OUT = Path(__file__).resolve().parents[2] / "bench" / "out"
#: Suites after which the image-fusion bench (thesis 6.3.4, its own scenes) is appended.
FUSION_SUITES = ("quick", "full")


def accuracy(suite_name: str, out: Path, *, acquire: str = "direct",
             quiet: bool = False, engine: dict[str, Any] | None = None,
             ) -> tuple[dict[str, Any], str]:
    """Run the accuracy evaluation; write its files under ``out``; return (result, markdown).

    ``engine``: keyword arguments of :func:`station.evaluation.engine.run_accuracy_distributed`
    (``scheduler``, ``workers``, ``unit_timeout_s``); None runs serially in this process.
    """
    acc, progress = _run("accuracy", suite_name, out, acquire=acquire, quiet=quiet,
                         engine=engine)
    md = ("### Accuracy against speed\n\n" + report.accuracy_markdown(acc)
          + "\n### The thesis side by side\n\n" + report.thesis_markdown(acc))
    if suite_name in FUSION_SUITES:
        md += _fusion_accuracy(out, progress)
    (out / "accuracy.md").write_text(md)
    cycle.annotate(acc, load_suite(suite_name))  # cycle_s for the charts, kept in the JSON
    report.write_json(out / "accuracy.json", acc)
    families = list(dict.fromkeys(r["family"] for r in acc["rows"]))
    for i, fam in enumerate(families):
        suffix = "" if i == 0 else f"_{fam}"
        charts.accuracy_speed(acc, out / f"accuracy_speed{suffix}.png", family=fam)
        if any(r.get("roc") for r in acc["rows"] if r["family"] == fam):
            charts.roc(acc, out / f"roc{suffix}.png", family=fam)
    return acc, md


def stability(suite_name: str, out: Path, *, acquire: str = "direct",
              quiet: bool = False, engine: dict[str, Any] | None = None,
              ) -> tuple[dict[str, Any], str]:
    """Run the stability sweeps; write their files under ``out``; return (result, markdown).

    ``engine`` as for :func:`accuracy`.
    """
    stab, progress = _run("stability", suite_name, out, acquire=acquire, quiet=quiet,
                          engine=engine)
    md = "### Stability\n\n" + report.stability_markdown(stab)
    if suite_name in FUSION_SUITES:
        md += _fusion_stability(out, progress)
    (out / "stability.md").write_text(md)
    charts.stability(stab, out / "stability.png")
    return stab, md


def _run(kind: str, suite_name: str, out: Path, *, acquire: str, quiet: bool,
         engine: dict[str, Any] | None) -> tuple[dict[str, Any], Progress]:
    """Run the ``kind`` bench (accuracy or stability) on ``suite_name``, on the engine or
    serially, and write ``out/<kind>.json``; returns the result and the progress sink."""
    suite = load_suite(suite_name)
    out.mkdir(parents=True, exist_ok=True)
    progress: Progress = (lambda text: None) if quiet else stderr_progress(kind)
    if engine is not None:
        from station.evaluation.engine import run_accuracy_distributed, run_stability_distributed

        distributed = run_accuracy_distributed if kind == "accuracy" else run_stability_distributed
        res = distributed(suite, acquire_mode=acquire, progress=not quiet, **engine)
    else:
        serial = run_accuracy if kind == "accuracy" else run_stability
        res = serial(suite, acquire_mode=acquire, progress=progress)
    report.write_json(out / f"{kind}.json", res)
    return res, progress


def _fusion_accuracy(out: Path, progress) -> str:
    """The dark-field fusion station against thesis 6.3.4 (its own scenes and recipes)."""
    from station.evaluation import fusion

    res = fusion.run_fusion_accuracy(progress=progress)
    report.write_json(out / "fusion_accuracy.json", res)
    return "\n### Image fusion, thesis 6.3.4 side by side\n\n" + fusion.fusion_markdown(res)


def _fusion_stability(out: Path, progress) -> str:
    from station.evaluation import fusion

    res = fusion.run_fusion_stability(progress=progress)
    report.write_json(out / "fusion_stability.json", res)
    return "\n### Image fusion: part shift and source drift\n\n" + fusion.stability_markdown(res)


def detection_limit(suite_name: str, out: Path, *, acquire: str = "direct",
                    quiet: bool = False, engine: dict[str, Any] | None = None,
                    ) -> tuple[dict[str, Any], str]:
    """The detection-limit sweep (quick; ``full`` suite: the full plan), serial or on the
    engine; write its files under ``out`` (one chart per method family); return (result,
    markdown)."""
    from station.evaluation import detection_limit as dl

    if acquire != "direct":
        raise ValueError("the detection-limit sweep acquires the scanner methods directly "
                         "and the camera methods through the devices (no --acquire)")
    out.mkdir(parents=True, exist_ok=True)
    progress = (lambda text: None) if quiet else stderr_progress("limit")
    full = suite_name == "full"
    res = dl.run_detection_limit("full" if full else suite_name, full=full, progress=progress,
                                 engine=engine)
    report.write_json(out / "detection_limit.json", res)
    md = "### Detection limit against cycle time\n\n" + dl.markdown(res)
    (out / "detection_limit.md").write_text(md)
    dl.charts(res, out)
    return res, md


def confusion(suite_name: str, out: Path, *, variants: list[str],
              quiet: bool = False) -> tuple[dict[str, Any], str]:
    """The class confusion matrix (serial, this process); files under ``out``."""
    from station.evaluation import confusion as cm

    progress = (lambda _t: None) if quiet else stderr_progress("confusion")
    res = cm.run_confusion(load_suite(suite_name), variants=variants, progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    report.write_json(out / "confusion.json", res)
    md = "### Defect classes: confusion matrix\n\n" + cm.markdown(res)
    (out / "confusion.md").write_text(md)
    return res, md


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="station bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=["accuracy", "stability", "limit", "rates", "current",
                                    "confusion"])
    p.add_argument("--parts", type=int, default=100,
                   help="rates: good parts judged per case (default 100)")
    p.add_argument("--family", action="append", default=None,
                   help="rates: only this family (repeatable; drawn lens, gob, headlamp)")
    p.add_argument("--variants", default="CMD,PSD",
                   help="confusion: the suite's variant labels, comma-separated")
    p.add_argument("--from", dest="source", type=Path, default=None,
                   help="current: the directory (or accuracy.json) of a saved accuracy run "
                        "(default: --out)")
    p.add_argument("--commit", default=None,
                   help="current: the commit the saved run measured (default: HEAD)")
    p.add_argument("--suite", default="quick", help="suite name in config/bench or a path")
    p.add_argument("--full", action="store_true", help="shorthand for --suite full")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"default {DEFAULT_OUT}")
    p.add_argument("--acquire", choices=["direct", "devices"], default="direct",
                   help="scanner methods: from the renders with the devices' noise model "
                        "(direct) or through the simulated devices")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    add_engine_arguments(p)
    args = p.parse_args(argv)
    suite = "full" if args.full else args.suite
    try:
        engine = engine_options(args)
        if args.what == "current":
            from station.evaluation.current import update_docs

            print(f"wrote {update_docs(args.source or args.out, commit=args.commit)}")
            return 0
        if args.what == "rates":
            md = rates(args.out, parts=args.parts, quiet=args.quiet, families=args.family)
        elif args.what == "confusion":
            _, md = confusion(suite, args.out, variants=args.variants.split(","),
                              quiet=args.quiet)
        elif args.what == "limit":
            _, md = detection_limit(suite, args.out, acquire=args.acquire, quiet=args.quiet,
                                    engine=engine)
        else:
            run = accuracy if args.what == "accuracy" else stability
            _, md = run(suite, args.out, acquire=args.acquire, quiet=args.quiet,
                        engine=engine)
    except ValueError as exc:
        print(f"station bench {args.what}: {exc}", file=sys.stderr)
        return 2
    print(md)
    print(f"\n(files in {args.out})", file=sys.stderr)
    return 0


def rates(out: Path, *, parts: int = 100, quiet: bool = False,
          families: list[str] | None = None) -> str:
    """Expected against measured error rates (:mod:`station.evaluation.rates`), serial;
    writes ``rates.json`` and ``rates.md`` to ``out`` and returns the Markdown."""
    from station.evaluation import rates as er

    if parts < 1:
        raise ValueError(f"--parts must be >= 1, got {parts}")
    out.mkdir(parents=True, exist_ok=True)
    progress = (lambda text: None) if quiet else stderr_progress("rates")
    res = er.run_rates(parts=parts, progress=progress,
                       families=tuple(families) if families else er.FAMILIES)
    report.write_json(out / "rates.json", res)
    md = "### Error rates: expected against measured\n\n" + er.markdown(res)
    (out / "rates.md").write_text(md)
    return md


def add_engine_arguments(p: argparse.ArgumentParser) -> None:
    """``--scheduler``, ``--workers``, ``--serial``, ``--unit-timeout-s`` (bench and replay)."""
    from station.evaluation.engine import DEFAULT_UNIT_TIMEOUT_S, SCHEDULER_ENV

    g = p.add_argument_group("engine (Dask)")
    g.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help=f"Dask scheduler, e.g. tcp://host:8786 (default: ${SCHEDULER_ENV}, "
                        "else a LocalCluster on this machine)")
    g.add_argument("--workers", type=int, default=None,
                   help="LocalCluster worker processes (default: the CPU count)")
    g.add_argument("--serial", action="store_true",
                   help="run every unit in this process, no Dask (no unit timeouts)")
    g.add_argument("--unit-timeout-s", type=float, default=DEFAULT_UNIT_TIMEOUT_S,
                   help="a work unit running longer is recorded as failed and its worker "
                        f"restarted (default {DEFAULT_UNIT_TIMEOUT_S:g} s)")


def engine_options(args: argparse.Namespace) -> dict[str, Any] | None:
    """The engine keyword arguments of parsed :func:`add_engine_arguments`, None for serial."""
    if args.serial:
        if args.scheduler or args.workers is not None:
            raise ValueError("--serial excludes --scheduler and --workers")
        return None
    return {"scheduler": args.scheduler, "workers": args.workers,
            "unit_timeout_s": args.unit_timeout_s}


if __name__ == "__main__":
    sys.exit(main())

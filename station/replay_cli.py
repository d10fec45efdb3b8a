"""``station replay``: re-judge archived parts with another recipe version (station/replay.py).

::

    station replay --recipe ID[@VERSION] --since DATE [--part-id GLOB]
                   [--scheduler tcp://HOST:8786 | --workers N | --serial]
                   [--var-dir DIR] [--archive-url URL] [--json] [-q]

Prints the confusion table (old against new verdicts) and the parts that changed, with
links to both results; writes the whole report to ``<var>/replays/<id>.json``. The
results store is only read. Exit status 0: every part replayed; 1: some could not be
(archive retired, ...; the report says which); 2: nothing to replay (no raw acquisitions
archived: ``store.save_raw`` was false) or a bad request.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

__all__ = ["add_parser", "cmd_replay"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    from station.evaluation.cli import add_engine_arguments

    r = sub.add_parser("replay", help="re-judge archived raw acquisitions with a recipe "
                       "version: confusion table old vs new verdicts",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("--recipe", required=True, metavar="ID[@VERSION]",
                   help="recipe and version to replay with (default version: the newest)")
    r.add_argument("--since", required=True, metavar="DATE",
                   help="parts inspected since, e.g. 2026-12-01 or 2026-12-01T06:00:00Z (UTC)")
    r.add_argument("--part-id", default=None, metavar="GLOB", help="only parts matching")
    r.add_argument("--var-dir", type=Path, default=None,
                   help="the station's var folder (default $LFINSPECT_VAR_DIR or var)")
    r.add_argument("--archive-url", default=None,
                   help="artifact root as the workers see it (fsspec URL; default the var "
                        "folder's artifacts)")
    r.add_argument("--json", action="store_true", help="print the report as JSON")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    add_engine_arguments(r)
    r.set_defaults(func=cmd_replay)


def cmd_replay(args: argparse.Namespace) -> int:
    from station.evaluation.cli import engine_options
    from station.replay import ReplayStore, confusion_markdown, prepare_replay, run_replay

    var_dir = args.var_dir or Path(os.environ.get("LFINSPECT_VAR_DIR", "var"))
    try:
        engine = engine_options(args)
        prepared = prepare_replay(var_dir, args.recipe, args.since, args.part_id,
                                  archive_root=args.archive_url)
        kw = {"serial": True} if engine is None else {
            "scheduler": engine["scheduler"], "workers": engine["workers"],
            "unit_timeout_s": engine["unit_timeout_s"]}
        report = run_replay(prepared, progress_bar=not args.quiet, **kw)
    except ValueError as exc:
        print(f"station replay: {exc}", file=sys.stderr)
        return 2
    ReplayStore(var_dir).save(report)
    if args.json:
        print(json.dumps({k: v for k, v in report.items() if k != "results"}, indent=1))
    else:
        print(confusion_markdown(report))
    print(f"\n(report in {ReplayStore(var_dir).path(report['replay_id'])})", file=sys.stderr)
    if report["failed"]:  # the table is incomplete: say so in the exit status too
        print(f"station replay: {len(report['failed'])} of {report['parts']} part(s) could not "
              "be replayed (the report lists why)", file=sys.stderr)
        return 1
    return 0

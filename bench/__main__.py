"""Run the benchmarks and print their tables: ``python -m bench [--full] [AREA ...]``."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import threading
import time
from pathlib import Path


def _areas() -> list[str]:
    here = Path(__file__).resolve().parent
    return sorted(
        m.name.removeprefix("bench_")
        for m in pkgutil.iter_modules([str(here)])
        if m.name.startswith("bench_")
    )


def _keep_alive(every_s: float = 15.0) -> threading.Event:
    """A line on stderr every ``every_s`` while the benchmarks run (an area prints its
    table only at its end, after minutes; stdout stays the tables alone) until the
    returned event is set or the process ends."""
    t0 = time.perf_counter()
    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(every_s):
            print(f"  (bench: still measuring, {time.perf_counter() - t0:.0f} s so far)",
                  file=sys.stderr, flush=True)

    threading.Thread(target=beat, name="bench-keep-alive", daemon=True).start()
    return stop


def main(argv: list[str] | None = None, *, prog: str = "python -m bench",
         epilog: str | None = None) -> int:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__, epilog=epilog)
    parser.add_argument("areas", nargs="*", help=f"areas to run (default: all of {_areas()})")
    parser.add_argument("--full", action="store_true", help="full sizes instead of quick mode")
    parser.add_argument("--no-docs", action="store_true",
                        help="do not rewrite the Current section of docs/benchmarks.md "
                             "and its charts after the accuracy area")
    args = parser.parse_args(argv)
    areas = args.areas or _areas()
    unknown = sorted(set(areas) - set(_areas()))
    if unknown:
        parser.error(f"unknown benchmark area(s) {unknown}; known: {_areas()}")
    print(f"(bench: {', '.join(areas)} in {'full' if args.full else 'quick'} mode; each "
          "table follows when its area is done)", file=sys.stderr, flush=True)
    _keep_alive()  # a daemon thread: it ends with the process
    for area in areas:
        module = importlib.import_module(f"bench.bench_{area}")
        t0 = time.perf_counter()
        print(f"\n## {area}\n", flush=True)
        print(module.run(quick=not args.full), flush=True)
        print(f"\n({area}: {time.perf_counter() - t0:.1f} s)", flush=True)
        if area == "accuracy" and not args.no_docs:
            from station.evaluation.cli import DEFAULT_OUT
            from station.evaluation.current import update_docs

            print(f"(Current section rewritten: {update_docs(DEFAULT_OUT)})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Run the benchmarks and print their tables: ``python -m bench [--full] [AREA ...]``."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import time
from pathlib import Path


def _areas() -> list[str]:
    here = Path(__file__).resolve().parent
    return sorted(
        m.name.removeprefix("bench_")
        for m in pkgutil.iter_modules([str(here)])
        if m.name.startswith("bench_")
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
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

"""The ``station`` command: serve the daemon, render scenes, inspect offline, run benchmarks.

``station inspect`` runs the daemon's own acquire → process → decide path
(:func:`station.runtime.run_inspection`, :func:`station.runtime.teach_recipe`)
against an in-process :class:`sim.bench.SimBench`, through the real drivers and
the simulators' wire protocols — only the REST layer and the store are left out.

Subcommands::

    station serve [--host H] [--port P] [--config station.yaml]
    station render SCENE [--setup scanner|area|collimated|display|schlieren|lfg] [--json]
    station inspect SCENE --method M [--reference SCENE] [--recipe ID] [--json]
    station bench [AREA ...] [--full]        # bench/bench_<AREA>.py, see BENCH_COMMANDS
    station replay --recipe ID[@VERSION] --since DATE [--part-id GLOB] [--scheduler ADDR]
"""

from __future__ import annotations

import argparse
import asyncio
import importlib
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["BENCH_COMMANDS", "inspect_scene", "main", "serve_settings"]

#: Extra ``station bench NAME ...`` commands: NAME → ``callable(argv) -> int``. Areas not
#: listed here dispatch to ``bench/bench_<NAME>.py`` through ``python -m bench``; add an
#: entry here for a benchmark that needs its own options.
BENCH_COMMANDS: dict[str, Callable[[list[str]], int]] = {}


def _evaluation(what: str) -> Callable[[list[str]], int]:
    # station bench accuracy|stability [--suite S] [--out DIR] ... (station.evaluation.cli)
    def run(argv: list[str]) -> int:
        from station.evaluation.cli import main as evaluation_main

        return evaluation_main([what, *argv])

    return run


BENCH_COMMANDS.update(accuracy=_evaluation("accuracy"), stability=_evaluation("stability"),
                      limit=_evaluation("limit"), rates=_evaluation("rates"),
                      current=_evaluation("current"), confusion=_evaluation("confusion"))


def _progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------- serve
def serve_settings(args: argparse.Namespace):
    """The settings ``station serve`` runs with: ``--config`` if given, else the file in
    ``STATION_CONFIG`` (the container and the systemd unit set only that), then the
    ``STATION_*`` environment and ``--host``/``--port``."""
    from station.settings import load_settings

    overrides = {k: v for k, v in (("host", args.host), ("port", args.port)) if v is not None}
    return load_settings(args.config, **overrides)


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from station.app import create_app

    try:
        settings = serve_settings(args)
    except ValueError as exc:
        print(f"station: {exc}", file=sys.stderr)
        return 2
    app = create_app(settings)
    _progress(f"station: {settings.mode} mode on http://{settings.host}:{settings.port} "
              f"(OpenAPI at /docs, data in {settings.var_dir})")

    class Server(uvicorn.Server):
        # uvicorn waits for open connections before the lifespan shutdown; open event
        # streams (dashboards) would hold it forever, so end them on the signal itself.
        def handle_exit(self, sig, frame) -> None:
            station = getattr(app.state, "station", None)
            loop = getattr(app.state, "loop", None)
            if station is not None and loop is not None:
                loop.call_soon_threadsafe(station.begin_close)
            super().handle_exit(sig, frame)

    config = uvicorn.Config(app, host=settings.host, port=settings.port, log_level="info",
                            timeout_graceful_shutdown=10)
    try:
        Server(config).run()
    except KeyboardInterrupt:
        # uvicorn re-raises the captured SIGINT after a clean lifespan shutdown;
        # by then the laser is off and the devices are closed, so exit quietly.
        _progress("station: stopped")
    return 0


# ---------------------------------------------------------------------------- render
def cmd_render(args: argparse.Namespace) -> int:
    import sim
    from sim.bench import SimBench

    bench = SimBench(scenes_dir=args.scenes_dir)
    try:
        scene = bench.resolve(args.scene)
    except ValueError as exc:
        print(f"station render: {exc}", file=sys.stderr)
        return 2
    _progress(f"rendering {scene.name!r} ({args.setup}) ...")
    t0 = time.perf_counter()
    out: dict[str, Any]
    if args.setup == "scanner":
        r = sim.render_scanner(scene)
        out = {"scene": scene.name, "setup": "scanner",
               "deflection_map": list(r.deflection_map.shape), "psd": list(r.psd.shape),
               "truth": [{"name": t.name, "kind": t.kind, "center_mm": list(t.center_mm),
                          "pixels": int(t.mask.sum())} for t in r.truth]}
    else:
        r = sim.render_camera(scene, emitter=args.setup)
        out = {"scene": scene.name, "setup": args.setup, "image_shape": list(r.image_shape),
               "emitter_shape": list(r.emitter_shape), "transport_nnz": int(r.transport.nnz),
               "truth": [{"name": t.name, "kind": t.kind, "center_mm": list(t.center_mm),
                          "pixels": int(t.mask.sum())} for t in r.truth]}
    out["seconds"] = round(time.perf_counter() - t0, 3)
    _progress(f"done in {out['seconds']} s (kept in the render cache; repeats load from it)")
    print(json.dumps(out) if args.json else json.dumps(out, indent=2))
    return 0


# ---------------------------------------------------------------------------- inspect
def default_recipe(method: str, recipes_dir: Path, recipe_id: str | None = None):
    """The recipe ``inspect`` uses: ``recipe_id``, else the first in ``recipes_dir`` for
    ``method`` (``lens-<method>`` preferred), else built-in defaults for the method."""
    from station.inspection.recipes import Recipe, load_recipe_dir

    recipes = load_recipe_dir(recipes_dir)
    if recipe_id is not None:
        if recipe_id not in recipes:
            raise ValueError(f"unknown recipe {recipe_id!r}; known: {sorted(recipes)}")
        return recipes[recipe_id]
    candidates = sorted((r for r in recipes.values() if r.method == method),
                        key=lambda r: (not r.id.startswith("lens-"), r.id))
    if candidates:
        return candidates[0]
    return Recipe(id=f"cli-{method}", method=method)


async def inspect_scene(
    scene: str | dict, method: str, *, reference: str | None = None,
    recipe_id: str | None = None, recipes_dir: Path | None = None,
    scenes_dir: Path | None = None, seed: int = 0,
) -> dict[str, Any]:
    """Inspect one simulated part as the daemon would; returns exactly the JSON object of
    ARCHITECTURE.md ("CLI": verdict, reason, defects, truth with CNR and detected, timings)."""
    from drivers.base import DeviceSet
    from pipeline import metrics
    from sim.bench import SimBench
    from station.fixtures import SimFixture
    from station.inspection.methods import MethodContext, get_method
    from station.runtime import run_inspection, teach_recipe
    from station.settings import REPO_ROOT

    recipes_dir = recipes_dir or REPO_ROOT / "config" / "recipes"
    recipe = default_recipe(method, recipes_dir, recipe_id)
    if recipe.method != method:
        raise ValueError(f"recipe {recipe.id!r} is for method {recipe.method!r}, not {method!r}")
    if reference is not None:
        # The named defect-free part is what the method teaches on; its lot gives the
        # good parts for k·σ statistics.
        n = recipe.teach.n_parts or max(len(recipe.teach.parts), 2)
        teach = recipe.teach.model_copy(update={
            "reference": reference, "parts": tuple(f"{reference}#{k}" for k in range(1, n + 1))})
        recipe = recipe.model_copy(update={"teach": teach})
    m = get_method(method)
    _progress(f"recipe {recipe.id} v{recipe.version} ({recipe.method})")
    kinds = tuple(m.devices)
    timings: dict[str, float] = {}
    async with SimBench(scenes_dir=scenes_dir, seed=seed, devices=kinds or ("scanner",)) as bench:
        bench.place_part(scene)  # validates before anything is started
        await bench.prime()
        drivers = DeviceSet(bench.make_drivers())
        try:
            await drivers.connect_all(timeout_s=10.0)
            ctx = MethodContext(devices=drivers, fixture=SimFixture(bench))
            t0 = time.perf_counter()
            taught: dict[str, Any] = {}
            if m.needs_teach or recipe.threshold.strategy == "sigma":
                async def progress(done: int, total: int, text: str) -> None:
                    _progress(f"teach {done}/{total}: {text}")

                taught = await teach_recipe(ctx, recipe, progress)
                timings["teach"] = time.perf_counter() - t0
            bench.place_part(scene)
            _, processed, decision, t = await run_inspection(ctx, recipe, taught)
            timings.update(t)
            render = bench.last_render
        finally:
            await drivers.make_safe_all()
            await drivers.close_all()
    truth_out = []
    truths = list(getattr(render, "truth", []) or [])
    masks = [t.mask for t in truths if t.mask.shape == processed.score.shape]
    if masks:
        try:
            cnrs = metrics.cnr_of_defects(processed.score, masks, valid_mask=processed.mask)
        except ValueError:  # a whole-part truth (an index shift) has no background ring
            cnrs = [float("nan")] * len(masks)
        match = metrics.match_detections(decision.labels, masks)
        for t, c, hit in zip(truths, cnrs, match.detected, strict=True):
            truth_out.append({"kind": t.kind,
                              "center_mm": [round(float(v), 4) for v in t.center_mm],
                              "cnr": None if c != c else round(float(c), 3),
                              "detected": bool(hit)})
    return {
        "verdict": decision.verdict,
        "reason": decision.reason,
        "defects": [{k: d[k] for k in ("center_mm", "area_mm2", "grade_mm", "score", "class",
                                       "signature") if k in d}
                    for d in decision.defects],
        "truth": truth_out,
        "timings_s": {k: round(v, 6) for k, v in timings.items()},
        "pose": decision.pose,
        "optics": decision.optics,
        "teach": _teach_report(taught),
        "expected_false_reject_rate": decision.expected_false_reject_rate,
    }


def _teach_report(taught: dict[str, Any]) -> dict[str, Any] | None:
    """``expected_false_reject_rate``, ``min_teach_parts`` and the rest of the taught lot's
    error-rate report (None without a taught ``sigma`` lot)."""
    from station.inspection.error_rate import TeachReport

    report = TeachReport.from_taught(taught)
    return report.content() if report is not None else None


def cmd_inspect(args: argparse.Namespace) -> int:
    from drivers.errors import StationError
    from station.inspection.methods import method_names

    if args.method not in method_names():
        print(f"station inspect: unknown method {args.method!r}; known: {method_names()}",
              file=sys.stderr)
        return 2
    try:
        out = asyncio.run(inspect_scene(
            args.scene, args.method, reference=args.reference, recipe_id=args.recipe,
            recipes_dir=args.recipes_dir, scenes_dir=args.scenes_dir, seed=args.seed))
    except (ValueError, OSError, StationError) as exc:  # StationError: a refused teach
        print(f"station inspect: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{out['verdict']}" + (f": {out['reason']}" if out["reason"] else ""))
        if out["teach"] is not None:
            t = out["teach"]
            print(f"  teach: {t['n_parts']} good parts, {t['samples_judged']} samples judged, "
                  f"limit {t['multiplier']:.2f}·σ: expected "
                  f"{t['expected_false_rejects_per_1000']:g} false rejects per 1000 parts; "
                  f"needs {t['min_teach_parts'] or '> 1000'} good parts for "
                  f"{t['target_rate']:g}")
        if out["pose"] is not None:
            sx, sy = out["pose"]["shift_mm"]
            print(f"  pose: shifted ({sx:+.2f}, {sy:+.2f}) mm, rotated "
                  f"{out['pose']['rotation_deg']:+.1f}° from the taught reference")
        if out.get("optics"):
            o = out["optics"]
            print(f"  optics: f {o['focal_mm']:.3f} mm ({o['power_dpt']:.3f} dpt), decentred "
                  f"({o['decenter_mm'][0]:+.3f}, {o['decenter_mm'][1]:+.3f}) mm")
        for d in out["defects"]:
            print(f"  {d.get('class', 'defect')} at ({d['center_mm'][0]:.2f}, "
                  f"{d['center_mm'][1]:.2f}) mm, "
                  f"{d['area_mm2']:.3f} mm², grade {d['grade_mm']:.3f} mm, score {d['score']:.3g}")
        for t in out["truth"]:
            print(f"  truth {t['kind']} at ({t['center_mm'][0]:.2f}, {t['center_mm'][1]:.2f}) mm:"
                  f" CNR {t['cnr']}, {'detected' if t['detected'] else 'missed'}")
    return 0 if out["verdict"] in ("OK", "NOK") else 1


# ---------------------------------------------------------------------------- bench
def cmd_bench(args: argparse.Namespace) -> int:
    argv = list(args.rest)
    if argv and argv[0] in BENCH_COMMANDS:
        return BENCH_COMMANDS[argv[0]](argv[1:])
    from station.settings import REPO_ROOT

    if str(REPO_ROOT) not in sys.path:
        sys.path.insert(0, str(REPO_ROOT))  # bench/ lives in the repository, not the wheel
    try:
        runner = importlib.import_module("bench.__main__")
    except ImportError as exc:
        print(f"station bench: the benchmarks need a source checkout ({exc})", file=sys.stderr)
        return 2
    return runner.main(argv, prog="station bench", epilog=(
        f"station bench {{{','.join(sorted(BENCH_COMMANDS))}}} --help: the evaluation "
        "commands' own options"))


# ---------------------------------------------------------------------------- main
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="station", description="Light-field inspection station.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("serve", help="run the daemon (REST API, OpenAPI at /docs)")
    s.add_argument("--host")
    s.add_argument("--port", type=int)
    s.add_argument("--config", type=Path,
                   help="station.yaml (default: $STATION_CONFIG, else config/station.yaml)")
    s.set_defaults(func=cmd_serve)

    r = sub.add_parser("render", help="render (or load from cache) a simulated part")
    r.add_argument("scene", help="scene name in config/scenes, path, or name#k")
    r.add_argument("--setup", default="scanner",
                   choices=["scanner", "area", "collimated", "display", "schlieren", "lfg"])
    r.add_argument("--scenes-dir", type=Path)
    r.add_argument("--json", action="store_true", help="one JSON object on stdout")
    r.set_defaults(func=cmd_render)

    i = sub.add_parser("inspect", help="inspect a simulated part offline (daemon's code path)")
    i.add_argument("scene", help="scene name in config/scenes, path, or name#k")
    i.add_argument("--method", required=True, help="cmd, emd, euclidean, psd, ...")
    i.add_argument("--reference", help="defect-free part the method teaches on")
    i.add_argument("--recipe", help="recipe id (default: the method's recipe in config/recipes)")
    i.add_argument("--recipes-dir", type=Path)
    i.add_argument("--scenes-dir", type=Path)
    i.add_argument("--seed", type=int, default=0, help="simulator noise seed")
    i.add_argument("--json", action="store_true", help="one JSON object on stdout")
    i.set_defaults(func=cmd_inspect)

    b = sub.add_parser("bench", help="run benchmarks: station bench [AREA ...] [--full]",
                       add_help=False)
    b.add_argument("rest", nargs=argparse.REMAINDER)
    b.set_defaults(func=cmd_bench)

    from station.replay_cli import add_parser as add_replay

    add_replay(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["bench"]:  # the rest is the benchmark's own, --help too (argparse's
        # REMAINDER does not take a leading option: `station bench --help` failed)
        return int(cmd_bench(argparse.Namespace(rest=argv[1:])) or 0)
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())

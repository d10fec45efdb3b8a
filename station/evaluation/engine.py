"""The bench on Dask: one work unit per (suite case, method variant), never a blocked sweep.

``station bench accuracy|stability`` runs its work units on a ``dask.distributed``
cluster: an embedded :class:`distributed.LocalCluster` on this machine when no
scheduler is given, or the cluster at ``--scheduler tcp://host:8786`` (or
``STATION_DASK_SCHEDULER``). Units:

- accuracy: one (family, variant) — teach, the lot, the defective parts: one table row;
- stability: one (variant, family, sweep) — teach on the nominal lot, then the sweep's
  values: one curve.

Each unit is a pure function of the suite and its name (every render and noise draw is
seeded, see :mod:`station.evaluation.runner`), and the results are assembled in the
serial run's order, so a distributed run gives the serial run's CNRs, verdicts and
tables bit for bit; only the timings differ.

Design choice: a unit that does not end within ``unit_timeout_s`` is recorded as a
failure ("timed out") under ``missing`` and its worker is restarted — a numba kernel
that releases the GIL cannot be interrupted inside a thread, only its process can be
ended — so one bad case never blocks a sweep. A unit that raises is recorded the same
way with the error. Work happens in worker *processes* (a nanny each), never in the
caller's.
"""

from __future__ import annotations

import asyncio
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from typing import IO, Any

from drivers.errors import StationError

__all__ = ["DEFAULT_UNIT_TIMEOUT_S", "SCHEDULER_ENV", "ProgressBar", "Unit", "UnitFailure",
           "accuracy_units", "assemble_accuracy", "assemble_stability", "dask_client",
           "map_units", "run_accuracy_distributed", "run_stability_distributed", "run_unit",
           "stability_units"]

#: Environment variable naming the scheduler (``tcp://host:8786``) without ``--scheduler``.
SCHEDULER_ENV = "STATION_DASK_SCHEDULER"
#: A work unit that has not ended after this long is recorded as failed (seconds).
DEFAULT_UNIT_TIMEOUT_S = 1800.0
#: Bounds of the user's choices.
MAX_UNIT_TIMEOUT_S = 7 * 24 * 3600.0
MAX_LOCAL_WORKERS = 256


# ---------------------------------------------------------------------------- units
@dataclass(frozen=True)
class Unit:
    """One work unit: what it computes and where its result goes in the serial order."""

    kind: str  # "accuracy" | "stability"
    order: int
    family: str
    variant: str
    sweep: int = -1  # stability: index into suite.sweeps
    acquire_mode: str = "direct"

    @property
    def key(self) -> str:
        """A Dask key naming the unit (unique within one run)."""
        tail = f"-sweep{self.sweep}" if self.sweep >= 0 else ""
        safe = "".join(c if c.isalnum() else "_" for c in f"{self.family}-{self.variant}")
        return f"bench-{self.kind}-{self.order:04d}-{safe}{tail}"

    @property
    def label(self) -> str:
        return f"{self.family} · {self.variant}" + (f" · sweep {self.sweep}"
                                                    if self.sweep >= 0 else "")


@dataclass(frozen=True)
class UnitFailure:
    """A unit that raised, or did not end in time."""

    unit: Unit
    why: str


def accuracy_units(suite: Any, acquire_mode: str = "direct") -> list[Unit]:
    """The accuracy run's units in the serial run's order (family, then its variants)."""
    out: list[Unit] = []
    for family in suite.families:
        for variant in suite.variants_for(family.name):
            out.append(Unit("accuracy", len(out), family.name, variant.label,
                            acquire_mode=acquire_mode))
    return out


def stability_units(suite: Any, acquire_mode: str = "direct") -> list[Unit]:
    """The stability run's units in the serial run's order (variant, family, sweep)."""
    from station.evaluation.stability import is_direct, sweeps_for

    labels = set(suite.stability_variants) or {v.label for v in suite.variants}
    out: list[Unit] = []
    for variant in (v for v in suite.variants if v.label in labels):
        for family in suite.families:
            for i, _ in sweeps_for(suite, variant, family,
                                   direct=is_direct(variant, acquire_mode)):
                out.append(Unit("stability", len(out), family.name, variant.label, i,
                                acquire_mode))
    return out


def run_unit(unit: Unit, suite_doc: dict[str, Any]) -> dict[str, Any]:
    """Compute one unit (on a worker): ``{"row"|"curve": ..., }`` or ``{"missing": ...}``."""
    from station.evaluation.suite import Suite

    suite = Suite.model_validate(suite_doc)
    return asyncio.run(_run_unit(suite, unit))


async def _run_unit(suite: Any, unit: Unit) -> dict[str, Any]:
    from station.evaluation.acquire import Acquirer
    from station.evaluation.runner import _quiet, run_variant
    from station.evaluation.stability import _sweep_variant, taught_runner
    from station.inspection.methods import method_names

    family = next(f for f in suite.families if f.name == unit.family)
    variant = next(v for v in suite.variants if v.label == unit.variant)
    base = {"variant": variant.label, "method": variant.method}
    if variant.method not in set(method_names()):
        why = "method not registered in station.inspection.methods"
        return {"missing": {**base, "family": family.name, "why": why}
                if unit.kind == "accuracy" else {**base, "why": why}}
    acquirer = Acquirer(suite.noise)
    if unit.kind == "accuracy":
        try:
            row = await run_variant(suite, family, variant, acquirer,
                                    acquire_mode=unit.acquire_mode)
        except (ValueError, NotImplementedError, StationError) as exc:
            return {"missing": {**base, "family": family.name, "why": str(exc)}}
        return {"row": row}
    try:
        async with taught_runner(suite, family, variant, acquirer,
                                 acquire_mode=unit.acquire_mode) as runner:
            curve = await _sweep_variant(runner, suite.sweeps[unit.sweep], _quiet)
    except (ValueError, NotImplementedError, StationError) as exc:
        return {"missing": {**base, "why": str(exc)}}
    return {"curve": curve}


# ---------------------------------------------------------------------------- assembly
def assemble_accuracy(suite: Any, units: Sequence[Unit], results: Sequence[Any],
                      *, acquire_mode: str, wall_s: float) -> dict[str, Any]:
    """The accuracy result of :func:`station.evaluation.runner.run_accuracy` from units."""
    rows, missing = [], []
    for unit, res in zip(units, results, strict=True):
        if isinstance(res, UnitFailure):
            missing.append({"variant": unit.variant, "method": _method_of(suite, unit.variant),
                            "family": unit.family, "why": res.why})
        elif "row" in res:
            rows.append(res["row"])
        else:
            missing.append(res["missing"])
    return {
        "suite": suite.name, "description": suite.description, "seed": suite.seed,
        "noise_model": suite.noise.describe(), "acquire_mode": acquire_mode,
        "rows": rows, "missing": missing, "wall_s": wall_s,
        "render_s": None,  # rendered on the workers; not summed
    }


def _method_of(suite: Any, label: str) -> str:
    return next((v.method for v in suite.variants if v.label == label), "")


def assemble_stability(suite: Any, units: Sequence[Unit], results: Sequence[Any],
                       *, wall_s: float) -> dict[str, Any]:
    """The stability result of :func:`station.evaluation.stability.run_stability` from units."""
    from station.evaluation.stability import selected_variants, stability_result

    missing: list[dict[str, str]] = []
    curves: dict[int, list[dict[str, Any]]] = {i: [] for i in range(len(suite.sweeps))}
    by_variant: dict[str, list[tuple[Unit, Any]]] = {}
    for unit, res in zip(units, results, strict=True):
        by_variant.setdefault(unit.variant, []).append((unit, res))
    for variant in selected_variants(suite, missing):
        for unit, res in by_variant.get(variant.label, []):
            if isinstance(res, UnitFailure):
                missing.append({"variant": variant.label, "method": variant.method,
                                "why": res.why})
            elif "curve" in res:
                curves[unit.sweep].append(res["curve"])
            else:
                missing.append(res["missing"])
    return stability_result(suite, curves, missing, wall_s)


# ---------------------------------------------------------------------------- cluster
_CLUSTER_LIFECYCLE = threading.Lock()


@contextmanager
def dask_client(scheduler: str | None = None, *, workers: int | None = None,
                threads_per_worker: int = 1, connect_timeout_s: float = 30.0,
                numba_threads: int | None = None) -> Iterator[Any]:
    """A :class:`distributed.Client` on ``scheduler`` (or ``STATION_DASK_SCHEDULER``), else
    on a fresh :class:`distributed.LocalCluster` of ``workers`` processes (default: the
    CPU count), closed on exit. Each LocalCluster worker's numba kernels use
    ``numba_threads`` threads (default: the cores shared out among the workers).

    Raises
    ------
    ValueError
        An address that is not ``tcp://host:port`` / ``tls://…`` / ``inproc://…``, a
        worker count out of 1..256, or a scheduler that does not answer within
        ``connect_timeout_s`` (the message names it).
    """
    from distributed import Client, LocalCluster

    address = scheduler or os.environ.get(SCHEDULER_ENV) or None
    if address is not None:
        address = address.strip()
        if not address.startswith(("tcp://", "tls://", "inproc://")) or len(address) > 512:
            raise ValueError(f"--scheduler {address!r}: expected tcp://host:port "
                             f"(or set {SCHEDULER_ENV})")
        try:
            client = Client(address, timeout=connect_timeout_s)
        except (OSError, TimeoutError) as exc:
            raise ValueError(f"Dask scheduler {address} did not answer within "
                             f"{connect_timeout_s:g} s ({exc}); start one with `dask "
                             f"scheduler` or leave --scheduler out for a LocalCluster") from exc
        try:
            yield client
        finally:
            client.close()
        return
    n = workers if workers is not None else max(1, os.cpu_count() or 1)
    if not 1 <= n <= MAX_LOCAL_WORKERS:
        raise ValueError(f"--workers must be 1..{MAX_LOCAL_WORKERS}, got {n}")
    # numba's parallel kernels would each start a thread per core in every worker: share
    # the cores out instead of oversubscribing them.
    numba_threads = numba_threads or max(1, (os.cpu_count() or 1) // n)
    # Starting and closing LocalClusters from several threads at once (concurrent replays
    # of the station) raced in distributed's loop set-up: "... is bound to a different
    # event loop" (issue 27). One at a time; the clusters then run side by side.
    with _CLUSTER_LIFECYCLE:
        cluster = LocalCluster(n_workers=n, threads_per_worker=threads_per_worker,
                               processes=True, dashboard_address="127.0.0.1:0",
                               host="127.0.0.1", env={"NUMBA_NUM_THREADS": str(numba_threads)})
        try:
            client = Client(cluster, timeout=connect_timeout_s)
        except BaseException:
            cluster.close()
            raise
    try:
        yield client
    finally:
        with _CLUSTER_LIFECYCLE:
            try:
                client.close()
            finally:
                cluster.close()


class ProgressBar:
    """A text progress bar for work units on ``stream`` (a redrawn line on a terminal,
    one line per finished unit otherwise)."""

    def __init__(self, total: int, *, title: str = "units", stream: IO[str] | None = None,
                 width: int = 30) -> None:
        self.total = total
        self.title = title
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.done = 0
        self.failed = 0
        self.t0 = time.perf_counter()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def line(self, last: str = "") -> str:
        frac = self.done / self.total if self.total else 1.0
        filled = round(frac * self.width)
        bar = "#" * filled + "-" * (self.width - filled)
        fails = f", {self.failed} failed" if self.failed else ""
        tail = f" · {last}" if last else ""
        return (f"[{bar}] {self.done}/{self.total} {self.title}{fails} · "
                f"{time.perf_counter() - self.t0:.0f} s{tail}")

    def update(self, last: str = "", *, failed: bool = False) -> None:
        self.done += 1
        self.failed += bool(failed)
        if self.tty:
            self.stream.write("\r" + self.line(last)[:160].ljust(160))
            if self.done >= self.total:
                self.stream.write("\n")
        else:
            self.stream.write(self.line(last) + "\n")
        self.stream.flush()


def map_units(client: Any, fn: Callable[..., Any], items: Sequence[Any], *args: Any,
              keys: Sequence[str] | None = None, timeout_s: float = DEFAULT_UNIT_TIMEOUT_S,
              on_done: Callable[[int, Any], None] | None = None, poll_s: float = 0.25,
              ) -> list[Any]:
    """``[fn(item, *args) for item in items]`` on the cluster, in the order of ``items``.

    An item whose call raises, or runs longer than ``timeout_s`` on a worker (the clock
    starts when a worker takes it), gives a :class:`UnitFailure` in its place; the worker
    of a timed-out call is restarted so the stuck computation ends. ``on_done(i, result)``
    is called as each item ends (for a progress bar).
    """
    if not 0 < timeout_s <= MAX_UNIT_TIMEOUT_S:
        raise ValueError(f"unit timeout must be in (0, {MAX_UNIT_TIMEOUT_S:g}] s, "
                         f"got {timeout_s!r}")
    from distributed import wait

    key_list: list[str | None] = list(keys) if keys is not None else [None] * len(items)
    futures = [client.submit(fn, item, *args, key=k, pure=False, retries=0)
               for item, k in zip(items, key_list, strict=True)]
    index = {f.key: i for i, f in enumerate(futures)}
    results: list[Any] = [None] * len(items)
    pending = set(futures)
    started: dict[str, float] = {}

    def _unit(i: int) -> Any:
        return items[i] if isinstance(items[i], Unit) else Unit("call", i, "", str(items[i]))

    def finish(i: int, res: Any) -> None:
        results[i] = res
        # Let the cluster forget the result: a kept key would be recomputed after a worker
        # restart (and holds worker memory until the run ends).
        futures[i].release()
        if on_done is not None:
            on_done(i, res)

    while pending:
        try:
            done, _ = wait(list(pending), timeout=poll_s, return_when="FIRST_COMPLETED")
        except TimeoutError:  # nothing ended within poll_s
            done = set()
        for f in done:
            pending.discard(f)
            i = index[f.key]
            if f.status == "finished":
                finish(i, f.result())
            else:
                exc = f.exception() if f.status == "error" else None
                why = (f"{type(exc).__name__}: {exc}" if exc is not None
                       else f"work unit {f.status}")
                finish(i, UnitFailure(_unit(i), why))
        if not pending:
            break
        now = time.monotonic()
        running: dict[str, str] = {}
        for worker, ks in client.processing().items():
            for k in ks:
                running[k] = worker
        stuck_workers = set()
        for f in list(pending):
            if f.key in running:
                t = started.setdefault(f.key, now)
                if now - t > timeout_s:
                    pending.discard(f)
                    stuck_workers.add(running[f.key])
                    f.cancel()
                    finish(index[f.key], UnitFailure(
                        _unit(index[f.key]),
                        f"timed out: did not end within {timeout_s:g} s on worker "
                        f"{running[f.key]} (recorded as failed; the worker was restarted)"))
        if stuck_workers:
            try:
                client.restart_workers(sorted(stuck_workers), timeout=60,
                                       raise_for_error=False)
            except Exception:  # a worker without a nanny: it stays busy, the sweep goes on
                pass
            for k in [k for k in started if k not in {f.key for f in pending}]:
                started.pop(k, None)
    return results


# ---------------------------------------------------------------------------- runs
def _run(kind: str, suite: Any, *, acquire_mode: str = "direct", scheduler: str | None = None,
         workers: int | None = None, unit_timeout_s: float = DEFAULT_UNIT_TIMEOUT_S,
         progress: bool = True, stream: IO[str] | None = None, client: Any = None,
         ) -> dict[str, Any]:
    """The ``kind`` run's units on ``client`` (else on :func:`dask_client` of ``scheduler``
    / ``workers``), a progress bar on ``stream`` unless ``progress`` is False, assembled
    as the serial run's result with an ``engine`` entry."""
    units = (accuracy_units if kind == "accuracy" else stability_units)(suite, acquire_mode)
    doc = suite.model_dump(mode="json")
    bar = ProgressBar(len(units), title=f"{kind} units", stream=stream) if progress else None

    def on_done(i: int, res: Any) -> None:
        if bar is not None:
            bar.update(units[i].label, failed=isinstance(res, UnitFailure) or "missing" in res)

    t0 = time.perf_counter()
    if client is not None:
        results = map_units(client, run_unit, units, doc, keys=[u.key for u in units],
                            timeout_s=unit_timeout_s, on_done=on_done)
    else:
        with dask_client(scheduler, workers=workers) as c:
            results = map_units(c, run_unit, units, doc, keys=[u.key for u in units],
                                timeout_s=unit_timeout_s, on_done=on_done)
    wall = time.perf_counter() - t0
    out = (assemble_accuracy(suite, units, results, acquire_mode=acquire_mode, wall_s=wall)
           if kind == "accuracy" else assemble_stability(suite, units, results, wall_s=wall))
    out["engine"] = _engine_info(units, results)
    return out


def run_accuracy_distributed(suite: Any, **options: Any) -> dict[str, Any]:
    """:func:`~station.evaluation.runner.run_accuracy` with its units on Dask; ``options``
    (``acquire_mode``, ``scheduler``, ``workers``, ``unit_timeout_s``, ``progress``,
    ``stream``, ``client``) as for the engine's ``_run``."""
    return _run("accuracy", suite, **options)


def run_stability_distributed(suite: Any, **options: Any) -> dict[str, Any]:
    """:func:`~station.evaluation.stability.run_stability` with its units on Dask;
    ``options`` as for :func:`run_accuracy_distributed`."""
    return _run("stability", suite, **options)


def _engine_info(units: Sequence[Unit], results: Sequence[Any]) -> dict[str, Any]:
    failed = [{"unit": asdict(r.unit), "why": r.why} for r in results
              if isinstance(r, UnitFailure)]
    return {"name": "dask", "units": len(units), "failed_units": failed}

"""Scale-out (issue 16): zarr raw archive against raw.npz, bench sweep on 1 vs 2 Dask
workers, replay parts/s.

``python -m bench scaleout`` (quick) / ``--full``. Prints Markdown tables:

1. *Raw archive*: a headlamp cover's deflection map (``headlamp-features``, 9×9 bins, the
   scene's own 64×84 samples and 2× that, 128×168) with the scanner's noise, as the
   station's ``raw.npz`` (``np.savez``, uncompressed) and as ``raw.zarr``
   (:mod:`station.store.archive`): bytes on disk, compression ratio, read rate (uncompressed
   MB/s, median of repeated reads, page cache warm), also through an fsspec ``file://`` URL.
2. *Bench sweep*: the accuracy units of a reduced suite on a LocalCluster of 1 and of 2
   worker processes (same machine, side by side, after a warm-up run); wall times and ratio.
3. *Replay*: parts/s of a replay of N archived parts, serial and on 1 and 2 workers.

Timings on a shared machine are noisy: read the ratios, measured side by side.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

SUITE = Path(__file__).resolve().parents[1] / "tests" / "evaluation" / "small_suite.yaml"


def _headlamp(spatial: tuple[int, int]):
    import sim
    from sim.devices.scanner import acquire_counts
    from station.inspection.methods.base import Acquisition

    r = sim.render_scanner("headlamp-features", spatial=spatial)
    counts = acquire_counts(r.deflection_map, np.random.default_rng(0), full_well_e=20000,
                            read_noise_counts=1.5, laser_drift=0.01)
    return Acquisition(data={"deflection_map": counts}, x_mm=r.x_mm, y_mm=r.y_mm,
                       meta={"bit_depth": 12, "angular": list(r.angular)})


def _timed(fn, n: int) -> float:
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def archive_table(quick: bool) -> str:
    from station.store import archive

    rows = ["| map (M×N×J×K, uint16) | raw MB | raw.npz MB | raw.zarr MB | ratio npz/zarr | "
            "read npz MB/s | read zarr MB/s | read zarr file:// MB/s | write zarr s |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    n = 5 if quick else 15
    for spatial in ((64, 84), (128, 168)):
        acq = _headlamp(spatial)
        raw = acq.data["deflection_map"]
        mb = raw.nbytes / 1e6
        with tempfile.TemporaryDirectory() as d:
            folder = Path(d) / "job"
            folder.mkdir()
            npz = folder / "raw.npz"
            np.savez(npz, **acq.data)
            t0 = time.perf_counter()
            archive.write_raw(folder, acq)
            t_write = time.perf_counter() - t0
            zsize = sum(f.stat().st_size for f in (folder / "raw.zarr").rglob("*")
                        if f.is_file())

            def read_npz(path=npz):
                with np.load(path) as f:
                    return f["deflection_map"]

            t_npz = _timed(read_npz, n)
            t_zarr = _timed(lambda f=folder: archive.open_raw(f / "raw.zarr"), n)
            t_url = _timed(lambda f=folder: archive.open_raw(f"file://{f}/raw.zarr"), n)
            assert np.array_equal(archive.open_raw(folder / "raw.zarr")[0]
                                  .data["deflection_map"], raw)
            rows.append(f"| {'×'.join(map(str, raw.shape))} | {mb:.2f} | "
                        f"{npz.stat().st_size / 1e6:.2f} | {zsize / 1e6:.3f} | "
                        f"{npz.stat().st_size / zsize:.1f} | {mb / t_npz:.0f} | "
                        f"{mb / t_zarr:.0f} | {mb / t_url:.0f} | {t_write:.3f} |")
    return "\n".join(rows)


def sweep_table(quick: bool) -> str:
    from station.evaluation import engine
    from station.evaluation.suite import load_suite

    suite = load_suite(SUITE)
    if not quick:
        suite = load_suite("quick")
    out = ["| LocalCluster | numba threads per worker | units | wall s | speed-up vs row 1 |",
           "|---|---:|---:|---:|---:|"]
    walls = []
    cores = os.cpu_count() or 1
    for w, nt in ((1, cores), (1, 1), (2, max(1, cores // 2))):
        with engine.dask_client(workers=w, numba_threads=nt) as c:
            engine.run_accuracy_distributed(suite, client=c, progress=False)  # warm-up
            t0 = time.perf_counter()
            acc = engine.run_accuracy_distributed(suite, client=c, progress=False)
            walls.append(time.perf_counter() - t0)
        out.append(f"| {w} worker(s) | {nt} | {acc['engine']['units']} | {walls[-1]:.1f} | "
                   f"{walls[0] / walls[-1]:.2f} |")
    return "\n".join(out)


def replay_table(quick: bool) -> str:
    from station import replay
    from station.evaluation import engine

    n = 120 if quick else 480
    with tempfile.TemporaryDirectory() as d:
        var = Path(d)
        since = build_archive(var, n)
        prepared = replay.prepare_replay(var, "replay-cmd@2", since)
        out = ["| engine | parts | wall s | parts/s |", "|---|---:|---:|---:|"]
        rep = replay.run_replay(prepared, serial=True)
        out.append(f"| serial (in process) | {rep['parts']} | {rep['wall_s']:.1f} | "
                   f"{rep['parts_per_s']:.1f} |")
        for w in (1, 2):
            with engine.dask_client(workers=w) as c:
                replay.run_replay({**prepared, "parts": prepared["parts"][:8]}, client=c)
                rep = replay.run_replay(prepared, client=c)
            out.append(f"| LocalCluster, {w} worker(s) | {rep['parts']} | "
                       f"{rep['wall_s']:.1f} | {rep['parts_per_s']:.1f} |")
    return "\n".join(out)


def build_archive(var: Path, n: int) -> str:
    """``n`` archived lens parts (24×24×5×5) judged by ``replay-cmd`` v1; returns --since."""
    import sim
    from sim.devices.scanner import acquire_counts
    from station.inspection.decide import decide
    from station.inspection.methods import get_method
    from station.inspection.methods.base import Acquisition
    from station.inspection.recipes import Recipe
    from station.store import Store, archive

    store = Store(var).open()
    renders = [sim.render_scanner(s, spatial=(24, 24), angular=(5, 5), rays_per_beam=4)
               for s in ("lens-biconvex-ok", "lens-biconvex-bubble")]
    method = get_method("cmd")

    def recipe(v: int, value: float) -> Recipe:
        return Recipe.model_validate({
            "id": "replay-cmd", "method": "cmd", "version": v,
            "acquisition": {"spatial": [24, 24], "angular": [5, 5]},
            "threshold": {"strategy": "fixed", "value": value},
            "masks": {"edge_margin_mm": 1.0}, "min_area_px": 1})

    v1, v2 = recipe(1, 2.0), recipe(2, 4.0)
    for v in (v1, v2):
        store.save_recipe_version(v.id, v.version, v.model_dump(mode="json"), "bench")
    t0 = time.time() - 3600
    for k in range(n):
        r = renders[k % 3 == 0]
        counts = acquire_counts(r.deflection_map, np.random.default_rng([16, k]),
                                full_well_e=20000, read_noise_counts=1.5, laser_drift=0.01)
        acq = Acquisition(data={"deflection_map": counts}, x_mm=r.x_mm, y_mm=r.y_mm,
                          meta={"bit_depth": 12})
        job = f"job-{k:05d}"
        store.insert_job({"job_id": job, "part_id": f"P-{k:05d}", "recipe_id": v1.id,
                          "recipe_version": 1, "created_at": t0 + k})
        dec = decide(method.process(acq, {}, v1), v1, {})
        store.finish_job(job, "Completed", dec.verdict, dec.reason, dec.content())
        archive.write_raw(store.artifact_dir(job), acq, {"job_id": job})
    store.close()
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t0 - 60))


def run(quick: bool) -> str:
    cores = os.cpu_count()
    return ("### Raw archive: zarr against raw.npz (headlamp cover)\n\n" + archive_table(quick)
            + f"\n\n### Bench sweep on Dask ({SUITE.name}, accuracy units; {cores} cores)\n\n"
            + sweep_table(quick)
            + "\n\n### Replay (CMD, 24×24×5×5 archived parts)\n\n" + replay_table(quick))

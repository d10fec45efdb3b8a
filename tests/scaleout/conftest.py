"""An archive of simulated inspected parts for the replay tests (built once per session).

240 parts of the biconvex lens at 24×24 samples, 5×5 bins: a good and a bubble render
(with the lot's variation), each acquired with its own seeded noise draw, judged by
recipe ``replay-cmd`` v1 (fixed threshold) exactly as the station does, stored as
completed results with their ``raw.zarr``. Version 2 raises the threshold, so some NOK
parts become OK on replay.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from tests.station.conftest import fake_method, mock_settings  # noqa: F401  (fixtures)

N_PARTS = 240
SETUP = {"spatial": (24, 24), "angular": (5, 5), "rays_per_beam": 4}


@pytest.fixture(scope="session", autouse=True)
def _one_numba_thread():
    # Tiny maps: numba's parallel rows cost more in thread hand-offs than they compute,
    # by orders of magnitude on a loaded 2-core machine (0.8 s against 2 ms per part).
    import numba

    n = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(n)


def _recipe(version: int, value: float) -> dict:
    return {"id": "replay-cmd", "method": "cmd", "version": version,
            "acquisition": {"spatial": [24, 24], "angular": [5, 5]},
            "threshold": {"strategy": "fixed", "value": value},
            "masks": {"edge_margin_mm": 1.0}, "min_area_px": 1}


@pytest.fixture(scope="session")
def archive_var(tmp_path_factory) -> dict:
    import sim
    from sim.devices.scanner import acquire_counts
    from station.inspection.decide import decide
    from station.inspection.methods import get_method
    from station.inspection.methods.base import Acquisition
    from station.inspection.recipes import Recipe
    from station.store import Store, archive

    var = tmp_path_factory.mktemp("replay-var")
    store = Store(var).open()
    renders = [sim.render_scanner(name, **SETUP)
               for name in ("lens-biconvex-ok", "lens-biconvex-bubble")]
    method = get_method("cmd")
    acqs, maxima = [], []
    v0 = Recipe.model_validate(_recipe(1, 1e9))  # threshold out of reach: max scores only
    for k in range(N_PARTS):
        r = renders[k % 3 == 0]  # every third part has the bubble
        counts = acquire_counts(r.deflection_map, np.random.default_rng([16, k]),
                                full_well_e=20000, read_noise_counts=1.5, laser_drift=0.01)
        acq = Acquisition(data={"deflection_map": counts}, x_mm=r.x_mm, y_mm=r.y_mm,
                          meta={"bit_depth": 12, "angular": list(r.angular),
                                "max_angle_deg": r.max_angle_deg, "acquired": "test"})
        p = method.process(acq, {}, v0)
        d = decide(p, v0, {})
        acqs.append(acq)
        maxima.append(float(p.score[d.mask].max()))
    # v1 rejects the upper half of the maxima, v2 only the upper quarter
    t1, t2 = (float(np.quantile(maxima, q)) for q in (0.5, 0.75))
    v1, v2 = Recipe.model_validate(_recipe(1, t1)), Recipe.model_validate(_recipe(2, t2))
    for v in (v1, v2):
        store.save_recipe_version(v.id, v.version, v.model_dump(mode="json"), "test")
    t0 = time.time() - 3600
    old = []
    for k, acq in enumerate(acqs):
        job = f"job-{k:04d}"
        part = f"{'LOT-A' if k < N_PARTS // 2 else 'LOT-B'}-{k:04d}"
        store.insert_job({"job_id": job, "part_id": part, "recipe_id": v1.id,
                          "recipe_version": 1, "created_at": t0 + k})
        d = decide(method.process(acq, {}, v1), v1, {})
        content = {**d.content(), "part_id": part}
        store.finish_job(job, "Completed", d.verdict, d.reason, content)
        archive.write_raw(store.artifact_dir(job), acq, {"job_id": job, "part_id": part})
        old.append(d.verdict)
    # one completed result of another recipe and one before --since: never selected
    store.insert_job({"job_id": "other", "part_id": "LOT-A-x", "recipe_id": "lens-emd",
                      "recipe_version": 1, "created_at": t0 + 1})
    store.finish_job("other", "Completed", "OK", None, {"verdict": "OK", "defects": []})
    store.insert_job({"job_id": "early", "part_id": "LOT-A-y", "recipe_id": v1.id,
                      "recipe_version": 1, "created_at": t0 - 86400 * 30})
    store.finish_job("early", "Completed", "OK", None, {"verdict": "OK", "defects": []})
    store.close()
    since = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t0 - 60))
    return {"var": Path(var), "since": since, "old": old, "t": (t1, t2)}

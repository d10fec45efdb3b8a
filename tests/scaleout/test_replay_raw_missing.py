"""``station replay`` where raw acquisitions were not kept (``store.save_raw: false``, the
default): refused with the cause, not a table of parts "replayed" as failed and exit 0;
a replay that could do only some parts exits 1 (issue 25 item 9)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from station import replay
from station.cli import main
from tests.scaleout.conftest import SETUP, _recipe


def _store_with_two_parts(var, *, raw_for=()):
    import sim
    from sim.devices.scanner import acquire_counts
    from station.inspection.methods.base import Acquisition
    from station.store import Store, archive

    store = Store(var).open()
    doc = _recipe(1, 1e9)
    store.save_recipe_version(doc["id"], 1, doc, "test")
    t0 = time.time() - 600
    r = sim.render_scanner("lens-biconvex-ok", **SETUP) if raw_for else None
    for k in range(2):
        job = f"job-{k}"
        store.insert_job({"job_id": job, "part_id": f"P-{k}", "recipe_id": doc["id"],
                          "recipe_version": 1, "created_at": t0 + k})
        store.finish_job(job, "Completed", "OK", None, {"verdict": "OK", "defects": []})
        if job in raw_for:
            counts = acquire_counts(r.deflection_map, np.random.default_rng([25, k]),
                                    full_well_e=20000, read_noise_counts=1.5, laser_drift=0.0)
            acq = Acquisition(data={"deflection_map": counts}, x_mm=r.x_mm, y_mm=r.y_mm,
                              meta={"bit_depth": 12, "angular": list(r.angular),
                                    "max_angle_deg": r.max_angle_deg, "acquired": "test"})
            archive.write_raw(store.artifact_dir(job), acq, {"job_id": job, "part_id": f"P-{k}"})
    store.close()
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t0 - 60))


def test_no_raw_archived_is_refused_with_the_cause(tmp_path, capsys):
    var = tmp_path / "var"
    since = _store_with_two_parts(var)
    with pytest.raises(ValueError, match="save_raw: true"):
        replay.prepare_replay(var, "replay-cmd", since)
    rc = main(["replay", "--recipe", "replay-cmd", "--since", since, "--serial",
               "--var-dir", str(var), "-q"])
    out = capsys.readouterr()
    assert rc == 2
    assert "none of the 2 parts" in out.err and "save_raw" in out.err
    assert "| old \\ new |" not in out.out  # no table of "failed" parts
    assert not (var / "replays").exists() or not any((var / "replays").iterdir())


def test_some_parts_without_raw_exit_1_and_are_listed(tmp_path, capsys):
    var = tmp_path / "var"
    since = _store_with_two_parts(var, raw_for=("job-0",))
    rc = main(["replay", "--recipe", "replay-cmd", "--since", since, "--serial",
               "--var-dir", str(var), "-q", "--json"])
    out = capsys.readouterr()
    assert rc == 1, out.err
    assert "1 of 2 part(s) could not be replayed" in out.err
    assert '"job_id": "job-1"' in out.out and "no raw archive" in out.out

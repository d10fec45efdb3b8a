"""station.evaluation.engine: the bench on a Dask LocalCluster equals the serial run."""

from __future__ import annotations

import io
import time

import pytest

from station.evaluation import engine
from station.evaluation.suite import Suite

TIMING_KEYS = {"process_s_median", "process_s_min", "process_s", "wall_s", "render_s",
               "engine"}


def strip_timings(x):
    if isinstance(x, dict):
        return {k: strip_timings(v) for k, v in x.items() if k not in TIMING_KEYS}
    if isinstance(x, list):
        return [strip_timings(v) for v in x]
    return x


@pytest.fixture(scope="module")
def client():
    with engine.dask_client(workers=2) as c:
        yield c


@pytest.fixture(scope="module")
def sweep_suite(small_suite) -> Suite:
    """The small suite with two variants and one short sweep (a reduced stability suite)."""
    doc = small_suite.model_dump(mode="json")
    doc["variants"] = [v for v in doc["variants"] if v["label"] in ("CMD", "EMD")]
    doc["variants"].append({"label": "no such method", "method": "nope"})
    doc["sweeps"] = [{"parameter": "shift_x_mm", "family": "lens",
                      "part": {"scene": "lens-biconvex-bubble"}, "values": [0.0, 2.0],
                      "lot_parts": 1},
                     {"parameter": "noise_scale", "family": "lens",
                      "part": {"scene": "lens-biconvex-bubble"}, "values": [1.0, 4.0],
                      "lot_parts": 1}]
    return Suite.model_validate(doc)


def test_units_follow_the_serial_order(small_suite, sweep_suite):
    acc = engine.accuracy_units(small_suite)
    assert [(u.family, u.variant) for u in acc] == [
        ("lens", v.label) for v in small_suite.variants_for("lens")]
    assert len({u.key for u in acc}) == len(acc)
    stab = engine.stability_units(sweep_suite)
    assert [(u.variant, u.sweep) for u in stab] == [
        ("CMD", 0), ("CMD", 1), ("EMD", 0), ("EMD", 1),
        ("no such method", 0)]  # the scanner-noise sweep applies to direct methods only


def test_distributed_accuracy_equals_serial(client, small_suite, small_accuracy):
    out = io.StringIO()
    acc = engine.run_accuracy_distributed(small_suite, client=client, stream=out)
    assert strip_timings(acc) == strip_timings(small_accuracy)  # CNRs, verdicts, rows, order
    assert acc["engine"] == {"name": "dask", "units": 4, "failed_units": []}
    lines = out.getvalue().splitlines()
    assert len(lines) == 4 and lines[-1].startswith("[" + "#" * 30 + "] 4/4 accuracy units")


def test_distributed_stability_equals_serial(client, sweep_suite):
    from station.evaluation import report
    from station.evaluation.stability import run_stability

    serial = run_stability(sweep_suite)
    dist = engine.run_stability_distributed(sweep_suite, client=client, progress=False)
    assert strip_timings(dist) == strip_timings(serial)
    assert report.stability_markdown(dist) == report.stability_markdown(serial)
    assert [m["variant"] for m in dist["missing"]] == ["no such method"]
    assert len(dist["sweeps"][0]["curves"]) == 2


def _sleepy(x: float) -> float:
    time.sleep(x)  # releases the GIL, like a stuck nogil kernel: only a restart ends it
    return x


def _boom(x: int) -> int:
    raise ValueError(f"bad unit {x}")


def test_a_stuck_unit_times_out_and_the_rest_completes(client):
    # warm-up: both workers import this module (seconds on a loaded machine), so the
    # clock below times the calls, not the imports
    assert engine.map_units(client, _sleepy, [0.0] * 4, timeout_s=300) == [0.0] * 4
    t0 = time.perf_counter()
    done = []
    res = engine.map_units(client, _sleepy, [0.0, 600.0, 0.1, 0.0], timeout_s=15.0,
                           on_done=lambda i, r: done.append(i))
    assert time.perf_counter() - t0 < 120
    assert res[0] == 0.0 and res[2] == 0.1 and res[3] == 0.0
    assert isinstance(res[1], engine.UnitFailure) and "timed out" in res[1].why
    assert sorted(done) == [0, 1, 2, 3]
    # the restarted worker serves new units
    assert engine.map_units(client, _sleepy, [0.0, 0.0], timeout_s=60) == [0.0, 0.0]
    err = engine.map_units(client, _boom, [7], timeout_s=60)
    assert isinstance(err[0], engine.UnitFailure) and "bad unit 7" in err[0].why


def test_bad_engine_options():
    with pytest.raises(ValueError, match="tcp://host:port"), engine.dask_client("localhost:1"):
        pass
    with pytest.raises(ValueError, match="did not answer"), \
            engine.dask_client("tcp://127.0.0.1:9", connect_timeout_s=1):
        pass
    with pytest.raises(ValueError, match="--workers"), engine.dask_client(workers=0):
        pass
    with pytest.raises(ValueError, match="unit timeout"):
        engine.map_units(None, _sleepy, [], timeout_s=0)


def test_progress_bar_lines():
    out = io.StringIO()
    bar = engine.ProgressBar(2, title="units", stream=out, width=4)
    bar.update("a")
    bar.update("b", failed=True)
    assert out.getvalue().splitlines()[0].startswith("[##--] 1/2 units · ")
    assert "2/2 units, 1 failed" in out.getvalue().splitlines()[1]

"""station.store.archive: raw acquisitions as zarr groups, read back through fsspec URLs."""

from __future__ import annotations

import numpy as np
import pytest

from station.inspection.methods.base import Acquisition
from station.store import archive


def _acq(seed: int = 0) -> Acquisition:
    rng = np.random.default_rng(seed)
    return Acquisition(data={"deflection_map": rng.integers(0, 4096, (40, 30, 5, 5),
                                                            dtype=np.uint16),
                             "psd": rng.random((40, 30, 2), dtype=np.float32)},
                       x_mm=np.linspace(-5, 5, 30), y_mm=np.linspace(-6, 6, 40),
                       meta={"bit_depth": 12, "angular": (5, 5), "gain": np.float32(2.0)},
                       timings_s={"acquisition": 0.5})


def test_roundtrip_through_path_and_file_url(tmp_path):
    acq = _acq()
    size = archive.write_raw(tmp_path / "job-1", acq, {"job_id": "job-1", "part_id": "P"})
    assert size > 0 and not (tmp_path / "job-1" / "raw.zarr.tmp").exists()
    for url in (tmp_path / "job-1" / "raw.zarr", f"file://{tmp_path}/job-1/raw.zarr",
                archive.raw_url(f"file://{tmp_path}", "job-1")):
        back, attrs = archive.open_raw(url)
        assert set(back.data) == {"deflection_map", "psd"}
        for k, v in acq.data.items():
            assert back.data[k].dtype == v.dtype and np.array_equal(back.data[k], v)
        assert np.array_equal(back.x_mm, acq.x_mm) and np.array_equal(back.y_mm, acq.y_mm)
        assert back.meta == {"bit_depth": 12, "angular": [5, 5], "gain": 2.0}
        assert attrs["job_id"] == "job-1" and attrs["format"] == archive.FORMAT


def test_memory_filesystem_url():
    import fsspec
    import zarr

    acq = _acq(1)
    g = zarr.open_group("memory://archive-test/job-2/raw.zarr", mode="w")
    for name, arr in acq.data.items():
        g.create_array(name, data=arr)
    g.attrs.update({"format": archive.FORMAT, "arrays": sorted(acq.data), "meta": {},
                    "x_mm": acq.x_mm.tolist(), "y_mm": acq.y_mm.tolist()})
    back, _ = archive.open_raw("memory://archive-test/job-2/raw.zarr")
    assert np.array_equal(back.data["deflection_map"], acq.data["deflection_map"])
    fsspec.filesystem("memory").rm("/archive-test", recursive=True)


def test_chunks_are_line_bands_and_compressed(tmp_path):
    import zarr

    counts = np.zeros((200, 100, 9, 9), np.uint16)
    counts[..., 4, 4] = 4000
    archive.write_raw(tmp_path / "j", Acquisition(data={"deflection_map": counts},
                                                  x_mm=np.arange(100.0), y_mm=np.arange(200.0)))
    arr = zarr.open_group(str(tmp_path / "j" / "raw.zarr"), mode="r")["deflection_map"]
    assert arr.chunks[1:] == (100, 9, 9) and 1 <= arr.chunks[0] < 200
    on_disk = sum(f.stat().st_size for f in (tmp_path / "j" / "raw.zarr").rglob("*")
                  if f.is_file())
    assert on_disk < counts.nbytes / 20


def test_bad_input_is_refused_and_writes_nothing(tmp_path):
    with pytest.raises(ValueError, match=r"1\.\.16 arrays"):
        archive.write_raw(tmp_path / "a", Acquisition(data={}, x_mm=np.zeros(1),
                                                      y_mm=np.zeros(1)))
    with pytest.raises(ValueError, match="plain identifier"):
        archive.write_raw(tmp_path / "a", Acquisition(data={"../x": np.zeros(2)},
                                                      x_mm=np.zeros(1), y_mm=np.zeros(1)))
    with pytest.raises(ValueError, match="metadata over"):
        archive.write_raw(tmp_path / "a", Acquisition(data={"m": np.zeros(2)},
                                                      x_mm=np.zeros(1), y_mm=np.zeros(1),
                                                      meta={"big": "x" * 300_000}))
    assert not (tmp_path / "a" / "raw.zarr").exists()
    with pytest.raises(FileNotFoundError, match="no raw archive"):
        archive.open_raw(tmp_path / "nothing" / "raw.zarr")
    import zarr

    g = zarr.open_group(str(tmp_path / "other.zarr"), mode="w")
    g.attrs["format"] = "something else"
    with pytest.raises(ValueError, match="not a raw archive"):
        archive.open_raw(tmp_path / "other.zarr")


async def test_station_archives_raw_as_zarr_and_retention_removes_it(mock_settings):
    import os

    from tests.station.conftest import mock_station, wait_result

    settings = mock_settings(store={"save_raw": True})
    async with mock_station(settings) as client:
        await client.post("/api/v1/recipes/fake/prepare", params={"wait": "true"})
        r = await client.post("/api/v1/jobs", json={"part_id": "P-1", "recipe_id": "fake"})
        assert r.status_code == 202, r.text
        res = await wait_result(client, r.json()["job_id"])
        assert res["result_state"] == "Completed", res
        job = r.json()["job_id"]
        folder = client.station.store.artifact_dir(job)
        _acq2, attrs = archive.open_raw(folder / "raw.zarr")
        assert attrs["part_id"] == "P-1" and attrs["recipe"]["id"] == "fake"
        assert res["content"]["artifacts"]["raw.zarr"] > 0
        assert not (folder / "raw.npz").exists()
        os.utime(folder, (0, 0))
        assert client.station.store.apply_retention(keep_results_days=90,
                                                    keep_artifacts_days=1) == 1
        assert not (folder / "raw.zarr").exists()

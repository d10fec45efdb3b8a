"""Render cache: hits return identical arrays, keys follow scene, setup and tracer version."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from sim import cache

SCENE = {"name": "cache-check", "object": {"kind": "lens"},
         "defects": [{"kind": "bubble", "center_mm": [1.0, 0.5, 0.0], "radius_mm": 0.5}],
         "scanner": {"spatial": [12, 12], "field_mm": [14, 14], "rays_per_beam": 4},
         "camera": {"shape": [12, 12], "pixel_mm": 1.0, "samples_per_pixel": 4}}


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("LFINSPECT_CACHE_DIR", str(tmp_path / "renders"))
    return tmp_path / "renders"


def _files(d):
    return sorted(p.name for p in d.glob("*.npz")) if d.exists() else []


def test_scanner_cache_hit_is_identical(cache_dir):
    a = sim.render_scanner(SCENE)
    files = _files(cache_dir)
    assert len(files) == 1 and files[0].startswith("scanner-cache-check-")
    b = sim.render_scanner(SCENE)
    assert _files(cache_dir) == files
    for field in ("deflection_map", "psd", "intensity", "x_mm", "y_mm", "object_mask"):
        x, y = getattr(a, field), getattr(b, field)
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)
    assert [t.name for t in a.truth] == [t.name for t in b.truth]
    np.testing.assert_array_equal(a.truth[0].mask, b.truth[0].mask)
    assert a.truth[0].center_mm == b.truth[0].center_mm
    # the cache is bypassed on request and the render is deterministic
    c = sim.render_scanner(SCENE, cache=False)
    np.testing.assert_array_equal(a.deflection_map, c.deflection_map)
    # no temporary files left behind
    assert not list(cache_dir.glob("*.tmp"))


def test_keys_follow_scene_and_setup(cache_dir):
    sim.render_scanner(SCENE)
    sim.render_scanner(SCENE, angular=(3, 3))
    moved = {**SCENE, "pose": {"shift_mm": [0.5, 0, 0]}}
    sim.render_scanner(moved)
    assert len(_files(cache_dir)) == 3
    key_a = cache.cache_key("scanner", {"a": 1}, {"b": 2}, "1")
    assert key_a != cache.cache_key("scanner", {"a": 1}, {"b": 2}, "2")
    assert key_a == cache.cache_key("scanner", {"a": 1}, {"b": 2}, "1")


def test_camera_cache_hit_is_identical(cache_dir):
    a = sim.render_camera(SCENE, "lfg")
    b = sim.render_camera(SCENE, "lfg")
    assert (a.transport != b.transport).nnz == 0
    assert a.transport.dtype == np.float32 == b.transport.dtype
    np.testing.assert_array_equal(a.object_mask, b.object_mask)
    np.testing.assert_array_equal(a.emitter["central_pixels"], b.emitter["central_pixels"])
    # a scanner-only change does not invalidate the camera render
    other = {**SCENE, "scanner": {"spatial": [20, 20]}}
    sim.render_camera(other, "lfg")
    assert len([f for f in _files(cache_dir) if f.startswith("camera-lfg")]) == 1


def test_a_torn_file_is_re_rendered(cache_dir):
    a = sim.render_scanner(SCENE)
    (path,) = cache_dir.glob("*.npz")
    path.write_bytes(b"not a zip file")
    b = sim.render_scanner(SCENE)
    np.testing.assert_array_equal(a.deflection_map, b.deflection_map)
    assert cache.load(path) is not None


def test_default_cache_dir(monkeypatch):
    monkeypatch.delenv("LFINSPECT_CACHE_DIR", raising=False)
    assert cache.cache_dir().parts[-2:] == (".cache", "renders")


def test_shared_cache_on_an_fsspec_url(monkeypatch, tmp_path):
    import fsspec

    monkeypatch.setenv("LFINSPECT_CACHE_DIR", str(tmp_path / "unused"))
    monkeypatch.setenv("LFINSPECT_CACHE_URL", "memory://render-cache-test/")
    mem = fsspec.filesystem("memory")
    try:
        a = sim.render_scanner(SCENE)
        (name,) = [p.rsplit("/", 1)[1] for p in mem.ls("/render-cache-test", detail=False)]
        assert name.startswith("scanner-cache-check-") and name.endswith(".npz")
        url = cache.cache_path("scanner", "x", "k")
        assert url == "memory://render-cache-test/scanner-x-k.npz"
        mem.pipe_file("/render-cache-test/scanner-x-k.npz", b"torn")
        assert cache.load(url) is None  # unreadable: re-render, never crash
        b = sim.render_scanner(SCENE)  # a hit from the shared cache
        np.testing.assert_array_equal(a.deflection_map, b.deflection_map)
        assert not (tmp_path / "unused").exists()
    finally:
        mem.rm("/render-cache-test", recursive=True)
    monkeypatch.setenv("LFINSPECT_CACHE_URL", f"file://{tmp_path}/shared")
    assert cache.cache_path("scanner", "x", "k") == tmp_path / "shared" / "scanner-x-k.npz"

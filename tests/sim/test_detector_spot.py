"""The scanner's optional detector spot (soft binning, ``detector_spot_bins``): off it is
the hard binning bit for bit, on it spreads each ray's power as a Gaussian over the bins,
deterministically, and it is part of the render's cache key."""

from __future__ import annotations

import math

import numpy as np
import pytest

import sim
from sim import cache as render_cache
from sim.scene import ScannerSetup

LENS = {"kind": "lens"}
KW = {"spatial": (12, 12), "field_mm": (24, 24), "rays_per_beam": 16, "cache": False}


def _scan(**kw):
    return sim.render_scanner({"object": LENS, "defects": [
        {"kind": "bubble", "center_mm": [0.0, 0.0, 0.0], "radius_mm": 1.0}]}, **{**KW, **kw})


def test_spot_off_is_the_hard_binning_and_leaves_the_dump_unchanged():
    hard = _scan()
    zero = _scan(detector_spot_bins=0.0)
    np.testing.assert_array_equal(hard.deflection_map, zero.deflection_map)
    # a zero spot is left out of the setup's dump, so every render key stays as it was
    assert "detector_spot_bins" not in ScannerSetup().model_dump()
    assert ScannerSetup(detector_spot_bins=0.5).model_dump()["detector_spot_bins"] == 0.5
    assert "detector_spot_bins" not in hard.setup


def test_spot_spreads_power_over_neighbour_bins_and_keeps_the_rest():
    hard = _scan()
    soft = _scan(detector_spot_bins=0.5)
    again = _scan(detector_spot_bins=0.5)
    np.testing.assert_array_equal(soft.deflection_map, again.deflection_map)  # deterministic
    # intensity and PSD are the rays' own (the PSD is its own sensor)
    np.testing.assert_array_equal(soft.psd, hard.psd)
    np.testing.assert_array_equal(soft.intensity, hard.intensity)
    # undeflected light (outside the part, centre of bin 4 of 9): the centre bin keeps the
    # share of a σ = 0.5 Gaussian within ±0.5 bin, each neighbour gets its tail
    centre = math.erf(0.5 / (0.5 * math.sqrt(2)))
    side = 0.5 * (math.erf(1.5 / (0.5 * math.sqrt(2))) - centre)
    assert soft.deflection_map[0, 0, 4, 4] == pytest.approx(centre * centre, rel=1e-5)
    assert soft.deflection_map[0, 0, 4, 5] == pytest.approx(centre * side, rel=1e-5)
    assert hard.deflection_map[0, 0, 4, 5] == 0.0
    # power is conserved where the spot stays on the detector (not at its outer bins)
    inner = soft.deflection_map[..., 1:-1, 1:-1].sum(axis=(-1, -2)) > 0
    total_soft = soft.deflection_map.sum(axis=(-1, -2))
    total_hard = hard.deflection_map.sum(axis=(-1, -2))
    assert (total_soft <= total_hard + 1e-5).all()
    np.testing.assert_allclose(total_soft[0, 0], total_hard[0, 0], rtol=1e-4)
    assert inner.any()
    # a wider spot flattens the distributions further
    wide = _scan(detector_spot_bins=1.5)
    assert wide.deflection_map[0, 0, 4, 4] < soft.deflection_map[0, 0, 4, 4]


def test_spot_is_in_the_cache_key_and_from_the_scene(tmp_path, monkeypatch):
    monkeypatch.setenv("LFINSPECT_CACHE_DIR", str(tmp_path))
    scene = {"object": LENS, "scanner": {"spatial": [6, 6], "field_mm": [24, 24],
                                         "rays_per_beam": 4}}
    hard = sim.render_scanner(scene)
    from_scene = sim.render_scanner({**scene, "scanner": {**scene["scanner"],
                                                          "detector_spot_bins": 0.7}})
    by_argument = sim.render_scanner(scene, detector_spot_bins=0.7)
    # three keys: the scene's own scanner block is part of the key too
    assert len(list(tmp_path.glob("*.npz"))) == 3
    assert sim.render_scanner(scene, detector_spot_bins=0.7).setup["detector_spot_bins"] == 0.7
    assert not np.array_equal(hard.deflection_map, from_scene.deflection_map)
    np.testing.assert_array_equal(from_scene.deflection_map, by_argument.deflection_map)
    key0 = render_cache.cache_key("scanner", {}, ScannerSetup().model_dump(mode="json"), "1")
    key1 = render_cache.cache_key("scanner", {}, ScannerSetup(detector_spot_bins=0.7)
                                  .model_dump(mode="json"), "1")
    assert key0 != key1


def test_spot_validation():
    with pytest.raises(ValueError, match="detector_spot_bins"):
        sim.render_scanner({"object": LENS}, detector_spot_bins=-1.0, **KW)
    with pytest.raises(ValueError, match="sampling: beam"):
        sim.render_scanner({"object": LENS}, detector_spot_bins=0.5, sampling="object_plane",
                           **KW)

"""pipeline.gradient.deflection_gradient: Eq. 6.4 against per-pixel loops of the distances."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.distances import cmd, emd, euclidean
from pipeline.gradient import deflection_gradient


def per_pixel(a: np.ndarray, d) -> np.ndarray:
    M, N = a.shape[:2]
    out = np.zeros((M, N))
    for m in range(1, M - 1):
        for n in range(1, N - 1):
            out[m, n] = 0.5 * np.hypot(d(a[m + 1, n], a[m - 1, n]), d(a[m, n + 1], a[m, n - 1]))
    return out


@pytest.fixture(scope="module")
def small_map() -> np.ndarray:
    rng = np.random.default_rng(0)
    a = rng.random((7, 8, 9, 9)) ** 3
    a[3, 4] = 0.0
    a[3, 4, 1, 7] = 2.0  # a scatterer/deflector in the middle
    return a


@pytest.mark.parametrize("method", ["auto", "quadratic", "sat", "fastcmd"])
def test_cmd_map_equals_per_pixel_loop(small_map, method):
    ref = per_pixel(small_map, cmd)
    got = deflection_gradient(small_map, cmd_method=method)
    assert got.dtype == np.float32 and got.shape == (7, 8)
    # float32 output: compare at its rounding.
    np.testing.assert_allclose(got, ref, rtol=2e-7, atol=1e-7 * ref.max())


@pytest.mark.parametrize("shape", [(5, 6, 3, 3), (4, 5, 10, 7), (4, 4, 1, 1)])
def test_cmd_map_other_angular_grids(shape):
    a = np.random.default_rng(0).random(shape)
    ref = per_pixel(a, cmd)
    for method in ("quadratic", "sat"):
        got = deflection_gradient(a, cmd_method=method)
        np.testing.assert_allclose(got, ref, rtol=2e-7, atol=1e-7 * ref.max())


def test_float32_and_uint16_inputs(small_map):
    ref = deflection_gradient(small_map)
    got32 = deflection_gradient(small_map.astype(np.float32))
    np.testing.assert_allclose(got32, ref, rtol=1e-4, atol=1e-4 * ref.max())
    counts = np.round(small_map * 1000).astype(np.uint16)
    got16 = deflection_gradient(counts)
    ref16 = per_pixel(counts.astype(np.float64), cmd)
    np.testing.assert_allclose(got16, ref16, rtol=1e-4, atol=1e-4 * ref16.max())


def test_border_is_zero_and_check_value():
    a = np.zeros((3, 3, 9, 9), np.float32)
    a[:, :, 4, 4] = 1.0
    a[2, 1] = 0.0
    a[2, 1, 4, 5] = 1.0
    g = deflection_gradient(a)
    assert g[1, 1] == pytest.approx(41 / 2)
    g[1, 1] = 0
    assert not g.any()


def test_tiny_maps_are_all_border():
    assert not deflection_gradient(np.ones((2, 5, 3, 3))).any()
    assert deflection_gradient(np.ones((1, 1, 3, 3))).shape == (1, 1)


def test_emd_map_equals_per_pixel_loop(small_map):
    ref = per_pixel(small_map, emd)
    got = deflection_gradient(small_map, distance="emd")
    np.testing.assert_allclose(got, ref, rtol=2e-7, atol=1e-7 * ref.max())
    # Scaling the whole map changes nothing for the EMD (normalised histograms).
    np.testing.assert_allclose(
        deflection_gradient(small_map.astype(np.float32) * 40, distance="emd"), got, rtol=1e-5
    )


def test_emd_map_dark_pixels_contribute_zero():
    a = np.zeros((3, 3, 3, 3))
    a[:, :, 1, 1] = 1.0
    a[0, 1] = 0.0  # no light above the centre
    a[1, 2] = 0.0
    a[1, 2, 0, 0] = 1.0
    g = deflection_gradient(a, distance="emd")
    assert g[1, 1] == pytest.approx(0.5 * emd(a[1, 2], a[1, 0]))


def test_euclidean_map_equals_per_pixel_loop(small_map):
    ref = per_pixel(small_map, euclidean)
    got = deflection_gradient(small_map, distance="euclidean")
    np.testing.assert_allclose(got, ref, rtol=2e-7, atol=1e-7 * ref.max())


def test_defect_stands_out_on_smooth_deflection_field():
    # A lens-like smooth field of peaks moving slowly across the angular grid,
    # with one position scattering its light over all bins: the CMD and EMD
    # gradients peak around the scatterer; the Euclidean one cannot tell it from
    # a one-bin step of the nominal field (why the thesis needs CMD/EMD, 6.1.3.2).
    M = N = 15
    a = np.zeros((M, N, 9, 9))
    for m in range(M):
        for n in range(N):
            a[m, n, 2 + (m * 5) // M, 2 + (n * 5) // N] = 1.0
    a[7, 7] = 1.0 / 81
    for distance in ("cmd", "emd"):
        g = deflection_gradient(a, distance=distance)
        peak = np.unravel_index(np.argmax(g), g.shape)
        assert max(abs(peak[0] - 7), abs(peak[1] - 7)) == 1, distance
    g = deflection_gradient(a, distance="euclidean")
    near = g[6:9, 6:9].max()
    g[5:10, 5:10] = 0
    assert near <= g.max()


def test_validation_messages():
    with pytest.raises(ValueError, match="4 dimensions"):
        deflection_gradient(np.ones((5, 5, 9)))
    with pytest.raises(ValueError, match="dtype"):
        deflection_gradient(np.ones((3, 3, 3, 3), bool))
    bad = np.ones((4, 4, 3, 3), np.float32)
    bad[0, 0, 0, 0] = np.nan  # a corner: no output uses it, still refused
    with pytest.raises(ValueError, match="1 NaN or infinite"):
        deflection_gradient(bad)
    with pytest.raises(ValueError, match="distance must be"):
        deflection_gradient(np.ones((3, 3, 3, 3)), distance="cosine")
    with pytest.raises(ValueError, match="cmd_method"):
        deflection_gradient(np.ones((3, 3, 3, 3)), cmd_method="magic")
    with pytest.raises(ValueError, match="negative"):
        deflection_gradient(-np.ones((3, 3, 3, 3)), distance="emd")
    with pytest.raises(ValueError, match="length >= 1"):
        deflection_gradient(np.ones((3, 0, 3, 3)))


def test_non_contiguous_input(small_map):
    view = np.asfortranarray(small_map)
    np.testing.assert_array_equal(deflection_gradient(view), deflection_gradient(small_map))


@pytest.mark.parametrize("distance", ["cmd", "euclidean"])
@pytest.mark.parametrize("where", [(0, 0), (0, 3), (2, 2), (5, 5)])
def test_large_map_path_still_refuses_nan(monkeypatch, distance, where):
    # Large maps are checked through their result and corners instead of a
    # full up-front scan; every NaN position must still be refused.
    from pipeline import gradient

    monkeypatch.setattr(gradient, "_SCAN_BYTES", 0)
    a = np.random.default_rng(0).random((6, 6, 3, 3)).astype(np.float32)
    a[(*where, 1, 1)] = np.nan
    with pytest.raises(ValueError, match="1 NaN or infinite"):
        deflection_gradient(a, distance=distance)


def test_overflow_is_reported_as_such(monkeypatch):
    from pipeline import gradient

    monkeypatch.setattr(gradient, "_SCAN_BYTES", 0)
    a = np.random.default_rng(0).random((6, 6, 3, 3)).astype(np.float32)
    a[2, 2, 1, 1] = 3e38  # finite, but the CMD transform overflows float32
    with pytest.raises(ValueError, match="overflow"):
        deflection_gradient(a)


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.uint16])
def test_quadratic_form_chunking_matches_per_pair(monkeypatch, dtype):
    # Force chunks of one and of three rows: the halo rows between chunks must
    # be handled exactly like a single product over the whole map.
    from pipeline import gradient

    a = (np.random.default_rng(0).random((11, 9, 4, 5)) * 900).astype(dtype)
    ref = deflection_gradient(a, cmd_method="sat")
    row_bytes = 9 * 20 * (8 if dtype == np.float64 else 8 if dtype == np.uint16 else 4)
    for rows in (1, 3):
        monkeypatch.setattr(gradient, "_CHUNK_BYTES", (rows + 2) * row_bytes)
        got = deflection_gradient(a, cmd_method="quadratic")
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-6 * ref.max())


@pytest.mark.parametrize("dtype", [np.float32, np.uint16])
def test_cmd_extra_memory_stays_within_input_size(dtype):
    import tracemalloc

    a = (np.random.default_rng(0).random((60, 50, 9, 9)) * 1000).astype(dtype)
    deflection_gradient(a)  # factor cached, kernels loaded
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        out = deflection_gradient(a)
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    assert out.shape == (60, 50)
    assert peak <= a.nbytes

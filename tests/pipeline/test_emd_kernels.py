"""pipeline._emd_kernels (network simplex, 3x3 closed-form dual) against the old solver and POT.

The old solver (successive shortest paths, ``pipeline._emd_kernels_reference``) is the
exactness reference: the new kernels must give the same EMD (<= 1e-9 relative here;
the issue asks <= 1e-6) on random, peaky, sparse, tied and lens-like inputs, and the
whole-map gradient must equal the old one at float32 precision, empty beams included.
"""

from __future__ import annotations

import numpy as np
import ot
import pytest

from pipeline import _emd_kernels as new
from pipeline import _emd_kernels_reference as old
from pipeline.distances import emd
from pipeline.gradient import deflection_gradient

SHAPES = [(1, 1), (1, 6), (6, 1), (2, 2), (2, 3), (3, 3), (4, 7), (9, 9), (16, 16)]


def l1_cost(shape) -> np.ndarray:
    j, k = np.mgrid[0 : shape[0], 0 : shape[1]]
    pos = np.stack([j.ravel(), k.ravel()], 1)
    return np.abs(pos[:, None, :] - pos[None, :, :]).sum(-1).astype(np.float64)


def pair(kind: str, shape, rng) -> tuple[np.ndarray, np.ndarray]:
    if kind == "random":
        return rng.random(shape), rng.random(shape)
    if kind == "peaky":
        f, h = rng.random(shape) ** 8, rng.random(shape) ** 8
        f.flat[rng.integers(f.size)] += 3.0
        h.flat[rng.integers(h.size)] += 2.0
        return f, h
    if kind == "sparse":
        f = (rng.random(shape) < 0.2).astype(float)
        h = (rng.random(shape) < 0.2).astype(float)
        f.flat[0] += 1.0
        h.flat[-1] += 1.0
        return f, h
    # tied: small integer counts, many equal supplies (degenerate pivots)
    return rng.integers(0, 3, shape).astype(float) + 1.0, rng.integers(0, 3, shape) + 1.0


def lens_like(M: int, N: int, J: int, K: int, rng) -> np.ndarray:
    """A spot per position whose centre drifts smoothly, on a faint noise floor."""
    j = np.arange(J)[:, None]
    k = np.arange(K)[None, :]
    out = np.empty((M, N, J, K), np.float32)
    for m in range(M):
        for n in range(N):
            cj = (J - 1) / 2 + (J / 3) * np.sin(2.0 * m / M - 1.0)
            ck = (K - 1) / 2 + (K / 3) * np.sin(2.0 * n / N - 1.0)
            out[m, n] = np.exp(-((j - cj) ** 2 + (k - ck) ** 2) / 0.72)
    return out + np.float32(2e-3) * rng.random(out.shape, dtype=np.float32)


def old_gradient(a: np.ndarray) -> np.ndarray:
    out = np.zeros(a.shape[:2], np.float32)
    old.emd_gradient(np.ascontiguousarray(a), out)
    return out


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("kind", ["random", "peaky", "sparse", "tied"])
def test_new_kernel_equals_old_kernel_and_pot(shape, kind):
    rng = np.random.default_rng(28)
    cost = l1_cost(shape)
    for _ in range(6):
        f, h = pair(kind, shape, rng)
        got, status = new.emd_pair(f, h)
        ref, ref_status = old.emd_pair(f, h)
        assert status == ref_status == new.STATUS_OK
        assert got == pytest.approx(ref, rel=1e-9, abs=1e-12)
        pot = ot.emd2(f.ravel() / f.sum(), h.ravel() / h.sum(), cost)
        assert got == pytest.approx(pot, rel=1e-9, abs=1e-12)


def test_3x3_closed_form_equals_old_kernel_on_many_pairs():
    # The 3x3 dual (centre at 0, edge bins in {-1, 0, 1}, corners at their best value)
    # against the flow solver on random, peaky, sparse and Dirac pairs.
    rng = np.random.default_rng(3)
    diracs = [np.eye(1, 9, i).reshape(3, 3) for i in range(9)]
    cases = [(f, h) for f in diracs for h in diracs]
    for kind in ("random", "peaky", "sparse", "tied"):
        cases += [pair(kind, (3, 3), rng) for _ in range(100)]
    for f, h in cases:
        got, _ = new.emd_pair(f, h)
        ref, _ = old.emd_pair(f, h)
        assert got == pytest.approx(ref, rel=1e-9, abs=1e-12)


def test_network_simplex_never_needs_its_fallback():
    # The pivot bound hands a pair to the old solver; on these inputs it must not be hit.
    rng = np.random.default_rng(5)
    for shape in [(9, 9), (4, 7), (16, 16)]:
        ws = new.alloc_workspace(*shape)
        for kind in ("random", "peaky", "sparse", "tied"):
            for _ in range(10):
                f, h = pair(kind, shape, rng)
                b = (f / f.sum() - h / h.sum()).ravel()
                got = new.tree_emd(b, shape[0], shape[1], ws)
                ref = old.emd_l1_work(b.copy(), shape[0], shape[1], old.alloc_workspace(*shape))
                assert got == pytest.approx(ref, rel=1e-9, abs=1e-12)
        pivots, fallbacks, _bound = ws[new.STATS]
        assert fallbacks == 0 and pivots > 0


def test_pivot_bound_hands_the_pair_to_the_old_solver():
    # Forced with a bound of one pivot: the answer stays exact and the hand-over is counted.
    rng = np.random.default_rng(8)
    ws = new.alloc_workspace(9, 9)
    ws[new.STATS][2] = 1
    for _ in range(5):
        f, h = pair("random", (9, 9), rng)
        b = (f / f.sum() - h / h.sum()).ravel()
        got = new.tree_emd(b, 9, 9, ws)
        assert got == pytest.approx(old.emd_pair(f, h)[0], rel=1e-9)
    assert ws[new.STATS][1] == 5


def test_identical_histograms_cost_nothing():
    rng = np.random.default_rng(0)
    f = rng.random((9, 9))
    assert new.emd_pair(f, f.copy())[0] == 0.0
    assert new.emd_pair(f[:3, :3], f[:3, :3])[0] == 0.0
    assert new.emd_pair(f, 3.0 * f)[0] == pytest.approx(0.0, abs=1e-14)


@pytest.mark.parametrize(
    "shape", [(7, 8, 9, 9), (6, 7, 3, 3), (5, 6, 4, 7), (5, 5, 1, 6), (4, 5, 1, 1)]
)
@pytest.mark.parametrize("kind", ["random", "peaky", "lens"])
def test_map_gradient_equals_old_kernel(shape, kind):
    rng = np.random.default_rng(6)
    if kind == "lens":
        a = lens_like(*shape, rng)
    elif kind == "peaky":
        a = (rng.random(shape) ** 8).astype(np.float32)
    else:
        a = rng.random(shape, dtype=np.float32)
    # empty beams (all-zero histograms): their pairs contribute 0, as before
    a[2, 2] = 0.0
    a[1, -1] = 0.0
    got = deflection_gradient(a, distance="emd")
    ref = old_gradient(a)
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-7 * max(float(ref.max()), 1e-30))
    assert np.count_nonzero(got == ref) >= 0.99 * got.size  # identical in float32, bar rounding


def test_map_gradient_one_bin_and_all_dark_are_zero_as_before():
    one_bin = np.random.default_rng(1).random((5, 6, 1, 1))
    assert not deflection_gradient(one_bin, distance="emd").any()
    assert not old_gradient(one_bin).any()
    dark = np.zeros((4, 4, 9, 9))
    assert not deflection_gradient(dark, distance="emd").any()
    assert emd(np.ones((1, 1)), 2.0 * np.ones((1, 1))) == 0.0


def test_nan_is_refused():
    a = np.random.default_rng(2).random((4, 4, 9, 9))
    a[1, 2, 3, 4] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        deflection_gradient(a, distance="emd")
    f = np.ones((9, 9))
    f[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        emd(f, np.ones((9, 9)))


@pytest.mark.parametrize("shape", [(3, 3), (9, 9), (4, 7)])
def test_batch_kernel_equals_pairwise(shape):
    rng = np.random.default_rng(7)
    f = rng.random((20, *shape)) ** 4 + 1e-6
    h = rng.random((20, *shape)) ** 4 + 1e-6
    out = np.empty(20)
    new.emd_batch(f, h, out)
    ref = [old.emd_pair(fi, hi)[0] for fi, hi in zip(f, h, strict=True)]
    np.testing.assert_allclose(out, ref, rtol=1e-9, atol=1e-12)


def test_greedy_tree_and_tie_rule_keep_the_pivot_count_down():
    # The comb start took ~43 pivots per random 9x9 pair; the greedy shortest-path tree
    # and the nearest-the-root pricing ties ~23 (module docstring). A regression in
    # either shows up here as a count above 28.
    rng = np.random.default_rng(11)
    ws = new.alloc_workspace(9, 9)
    for _ in range(200):
        f, h = pair("random", (9, 9), rng)
        b = (f / f.sum() - h / h.sum()).ravel()
        new.tree_emd(b, 9, 9, ws)
    pivots, fallbacks, _bound = ws[new.STATS]
    assert fallbacks == 0
    assert 15 < pivots / 200 < 28


def test_grid_too_large_for_int32_keys_stays_exact():
    # 127 x 127 bins exceed the int32 pricing keys' range (the pair is handed to the
    # reference solver); the answer stays exact.
    rng = np.random.default_rng(12)
    f = np.zeros((127, 127))
    h = np.zeros((127, 127))
    f.flat[rng.integers(f.size, size=5)] = 1.0
    h.flat[rng.integers(h.size, size=5)] = 1.0
    got, status = new.emd_pair(f, h)
    ref, _ = old.emd_pair(f, h)
    assert status == new.STATUS_OK
    assert got == pytest.approx(ref, rel=1e-12)

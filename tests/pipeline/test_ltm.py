"""ScatterCount / ScatterWidth on sparse transport matrices, against a dense reference."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from pipeline import ltm


def _reference(dense: np.ndarray, t: float, n_u: int | None = None):
    sc = np.zeros(dense.shape[0])
    sw = np.zeros(dense.shape[0])
    for i, row in enumerate(dense):
        idx = np.flatnonzero(row >= t)
        sc[i] = idx.size
        if idx.size:
            if n_u is None:
                sw[i] = idx.max() - idx.min()
            else:
                u, v = idx % n_u, idx // n_u
                sw[i] = max(u.max() - u.min(), v.max() - v.min())
    return sc, sw


def _random_transport(rng, s=60, v=6, u=7):
    dense = np.zeros((s, v * u), dtype=np.float32)
    for i in range(s):
        k = rng.integers(0, 6)
        dense[i, rng.choice(v * u, size=k, replace=False)] = rng.uniform(0, 10, size=k)
    return dense


@pytest.mark.parametrize("fmt", ["csr", "csc", "coo"])
def test_features_match_the_definition(fmt):
    rng = np.random.default_rng(0)
    dense = _random_transport(rng)
    t = 3.0
    sc, sw = ltm.scatter_features(sp.csr_matrix(dense).asformat(fmt), t)
    ref_sc, ref_sw = _reference(dense, t)
    assert np.array_equal(sc, ref_sc)
    assert np.array_equal(sw, ref_sw)
    sc2, sw2 = ltm.scatter_features(
        sp.csr_matrix(dense), t, emitter_shape=(6, 7), width="chebyshev", image_shape=(6, 10)
    )
    ref_sc2, ref_sw2 = _reference(dense, t, n_u=7)
    assert np.array_equal(sc2.ravel(), ref_sc2)
    assert np.array_equal(sw2.ravel(), ref_sw2)
    assert sc2.shape == (6, 10) and sc2.dtype == np.float32


def test_single_feature_wrappers_and_duplicates():
    # Duplicates in a non-canonical CSR are summed, not counted twice.
    data = np.array([2.0, 2.0, 5.0], dtype=np.float32)
    m = sp.csr_matrix((data, np.array([1, 1, 4]), np.array([0, 3, 3])), shape=(2, 6))
    m.has_canonical_format = False
    assert ltm.scatter_count(m, 3.0).tolist() == [2.0, 0.0]
    assert ltm.scatter_width(m, 3.0).tolist() == [3.0, 0.0]


def test_scattering_pixel_stands_out():
    # A clean pixel sees one display pixel; a scattering pixel a wide spot.
    s, p = 100, 400
    t = sp.lil_matrix((s, p), dtype=np.float32)
    for i in range(s):
        t[i, (i * 3) % p] = 50.0
    t[42, 200:260] = 2.0
    sc, sw = ltm.scatter_features(t.tocsr(), 1.0)
    assert sc[42] == 61 and np.all(np.delete(sc, 42) == 1)
    assert sw[42] > 50 and np.all(np.delete(sw, 42) == 0)


def test_noise_threshold_controls_false_entries():
    rng = np.random.default_rng(0)
    n_src = 2000
    noise = rng.normal(0, 1.0, size=(500, n_src)).astype(np.float32)
    t = ltm.noise_threshold(1.0, n_src, false_per_pixel=0.01)
    assert 4.0 < t < 5.0
    sc = ltm.scatter_count(sp.csr_matrix(np.where(noise > 0, noise, 0)), t)
    assert sc.mean() < 0.05


def test_validation():
    m = sp.csr_matrix(np.ones((4, 3)))
    with pytest.raises(ValueError, match=r"scipy\.sparse"):
        ltm.scatter_count(np.ones((4, 3)), 1.0)
    with pytest.raises(ValueError, match="positive"):
        ltm.scatter_count(m, 0.0)
    with pytest.raises(ValueError, match="image_shape"):
        ltm.scatter_count(m, 1.0, image_shape=(3, 3))
    with pytest.raises(ValueError, match="emitter_shape"):
        ltm.scatter_width(m, 1.0, width="chebyshev")
    with pytest.raises(ValueError, match="width"):
        ltm.scatter_width(m, 1.0, width="euclid")
    with pytest.raises(ValueError, match="false_per_pixel"):
        ltm.noise_threshold(1.0, 10, false_per_pixel=20)


def test_per_pixel_threshold():
    dense = np.array([[5.0, 5.0, 0.0], [5.0, 5.0, 5.0]], dtype=np.float32)
    sc, sw = ltm.scatter_features(sp.csr_matrix(dense), np.array([1.0, 6.0]))
    assert sc.tolist() == [2.0, 0.0] and sw.tolist() == [1.0, 0.0]
    t = ltm.noise_threshold(np.array([1.0, 2.0]), 100)
    assert t.shape == (2,) and t[1] == pytest.approx(2 * t[0])
    with pytest.raises(ValueError, match="one value per row"):
        ltm.scatter_count(sp.csr_matrix(dense), np.ones(3))

"""Coded-series decoding and Hadamard multiplexing on synthetic camera data."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import multiplex as mx


def _render_series(codes_seen, size, *, code, gain, rng, sigma, ambient):
    """Camera images of a coded series: pixel (m, n) sees display coordinate codes_seen[m, n]
    (or -1 = nothing) with a per-pixel gain, an ambient offset and Gaussian noise."""
    planes = mx.coded_bit_planes(size, code=code)
    lit = codes_seen >= 0
    bits = np.zeros((planes.shape[0], *codes_seen.shape), dtype=bool)
    bits[:, lit] = planes[:, codes_seen[lit]]
    on = gain * lit
    pat = ambient + on * bits + rng.normal(0, sigma, bits.shape)
    com = ambient + on * ~bits + rng.normal(0, sigma, bits.shape)
    return pat, com


def test_gray_code_roundtrip_and_single_bit_steps():
    u = np.arange(1024)
    g = mx.gray_encode(u)
    assert np.array_equal(mx.gray_decode(g), u)
    # Neighbours differ in exactly one bit: the property that bounds errors.
    diff = g[1:] ^ g[:-1]
    assert np.all((diff & (diff - 1)) == 0)


@pytest.mark.parametrize("size,bits", [(1, 1), (2, 1), (3, 2), (64, 6), (65, 7), (500, 9)])
def test_code_bit_count(size, bits):
    assert mx.code_bit_count(size) == bits


@pytest.mark.parametrize("code", ["gray", "binary"])
def test_decode_recovers_coordinates_despite_gain_and_ambient(code):
    rng = np.random.default_rng(0)
    size = 37
    seen = rng.integers(-1, size, size=(24, 30))
    gain = rng.uniform(20, 200, size=seen.shape)  # vignetting / part transmission
    ambient = rng.uniform(0, 500, size=seen.shape)  # no global threshold could fit all
    pat, com = _render_series(seen, size, code=code, gain=gain, rng=rng, sigma=2.0, ambient=ambient)
    coord, valid = mx.decode_coded_series(pat, com, size=size, noise_sigma=2.0, code=code)
    assert np.array_equal(valid, seen >= 0)
    assert np.array_equal(coord[valid], seen[valid])
    assert np.all(coord[~valid] == -1)


def test_unlit_and_out_of_range_codes_are_invalid():
    rng = np.random.default_rng(0)
    size = 5  # 3 bits: codes 5..7 do not exist
    planes = np.zeros((3, 1, 2))
    pat = planes + rng.normal(0, 1, planes.shape)
    com = planes + rng.normal(0, 1, planes.shape)
    # pixel 0: nothing lit; pixel 1: binary code 7 (all bits one), outside the display
    pat[:, 0, 1] += 100
    coord, valid = mx.decode_coded_series(pat, com, size=size, noise_sigma=1.0, code="binary")
    assert not valid.any()
    assert np.all(coord == -1)


def test_gray_errors_stay_small_where_a_pixel_straddles_two_display_pixels():
    # A camera pixel that sees display pixels u and u+1 equally: in Gray code the
    # two differ in one bit, whose pattern and complement are equal -> invalid or
    # decoded to u or u+1; binary can be off by many pixels.
    size = 64
    u = np.arange(size - 1)
    errs = {}
    for code in ("gray", "binary"):
        planes = mx.coded_bit_planes(size, code=code).astype(float)
        mix = 0.5 * (planes[:, u] + planes[:, u + 1])  # (B, size-1)
        pat = mix[:, None, :] * 100 + 1e-3 * np.arange(size - 1)  # tie broken upwards
        com = (1 - mix)[:, None, :] * 100
        coord, _ = mx.decode_coded_series(pat, com, size=size, noise_sigma=0.0, code=code)
        errs[code] = np.min(np.abs(coord[0][None, :] - np.stack([u, u + 1])), axis=0)
    assert errs["gray"].max() == 0
    assert errs["binary"].max() >= 16


def test_decode_validation():
    z = np.zeros((3, 4, 4))
    with pytest.raises(ValueError, match="bit planes"):
        mx.decode_coded_series(z, z, size=100, noise_sigma=1.0)
    with pytest.raises(ValueError, match="shape"):
        mx.decode_coded_series(z, z[:, :2], size=8, noise_sigma=1.0)
    with pytest.raises(ValueError, match="code"):
        mx.decode_coded_series(z, z, size=8, noise_sigma=1.0, code="hex")
    with pytest.raises(ValueError, match="noise_sigma"):
        mx.decode_coded_series(z, z, size=8, noise_sigma=np.ones((2, 2)))
    with pytest.raises(ValueError, match="positive integer"):
        mx.code_bit_count(0)


def test_noise_sigma_from_differences():
    rng = np.random.default_rng(0)
    base = rng.uniform(0, 1000, size=(64, 64))
    a = base + rng.normal(0, 3.0, base.shape)
    b = base + rng.normal(0, 3.0, base.shape)
    assert mx.noise_sigma_from_differences(a, b) == pytest.approx(3.0, rel=0.05)


@pytest.mark.parametrize("ordering", ["natural", "sequency"])
@pytest.mark.parametrize("n_sources", [1, 3, 10, 31, 50])
def test_demultiplex_inverts_the_s_matrix(n_sources, ordering):
    rng = np.random.default_rng(0)
    pats = mx.multiplex_patterns(n_sources, ordering=ordering)
    n = mx.s_matrix_order(n_sources)
    assert pats.shape == (n, n_sources)
    x = rng.uniform(0, 1, size=(n_sources, 5, 7)).astype(np.float32)
    y = np.tensordot(pats.astype(np.float32), x, axes=1)
    assert np.allclose(mx.demultiplex(y, n_sources, ordering=ordering), x, atol=1e-5)


def test_s_matrix_properties_and_walsh_order():
    pats = mx.multiplex_patterns(15)
    # Every S-matrix row lights (n+1)/2 sources: the light-efficiency gain.
    assert np.all(pats.sum(axis=1) == 8)
    h = mx.hadamard_matrix(16, ordering="sequency")
    changes = np.count_nonzero(np.diff(h, axis=1), axis=1)
    assert np.array_equal(changes, np.arange(16))
    assert np.array_equal(h @ h.T, 16 * np.eye(16))


def test_multiplexing_gains_snr_over_single_source_scanning():
    rng = np.random.default_rng(0)
    n_src, sigma = 63, 1.0
    x = rng.uniform(0, 10, size=(n_src, 400))
    single = x + rng.normal(0, sigma, x.shape)
    pats = mx.multiplex_patterns(n_src).astype(float)
    y = pats @ x + rng.normal(0, sigma, (pats.shape[0], x.shape[1]))
    demux = mx.demultiplex(y, n_src)
    gain = np.std(single - x) / np.std(demux - x)
    assert gain == pytest.approx((63 + 1) / (2 * np.sqrt(63)), rel=0.1)  # Harwit-Sloane: 4.03


def test_transport_from_scan_and_multiplexed_agree_with_truth():
    rng = np.random.default_rng(0)
    h, w, p = 6, 8, 20
    dense = np.zeros((h * w, p), dtype=np.float32)
    hit = rng.integers(0, p, size=h * w)
    dense[np.arange(h * w), hit] = 100.0
    dense[5, :] = 30.0  # a scattering pixel sees every source
    dark = np.full((h, w), 50.0)
    sigma = 1.0
    scan = (dense.T.reshape(p, h, w) + dark + rng.normal(0, sigma, (p, h, w))).astype(np.float32)
    t_scan, s_scan = mx.transport_from_scan(scan, dark=dark, noise_sigma=sigma, k=5)
    assert np.allclose(t_scan.toarray(), dense, atol=5 * sigma)
    assert s_scan == sigma
    pats = mx.multiplex_patterns(p).astype(np.float32)
    n = pats.shape[0]
    meas = (pats @ dense.T).reshape(n, h, w) + dark + rng.normal(0, sigma, (n, h, w))
    t_mux, s_mux = mx.transport_from_multiplexed(meas, p, dark=dark, k=5, block_pixels=7,
                                                 noise="global")
    assert t_mux.shape == (h * w, p)
    assert s_mux == pytest.approx(sigma * 2 * np.sqrt(n) / (n + 1), rel=0.35)
    assert np.array_equal(t_mux.toarray() > 0, dense > 0)
    assert np.allclose(t_mux.toarray(), dense, atol=6 * s_mux)


def test_transport_validation():
    with pytest.raises(ValueError, match="shape"):
        mx.transport_from_scan(np.zeros((4, 4)))
    with pytest.raises(ValueError, match="multiplexed images"):
        mx.transport_from_multiplexed(np.zeros((5, 2, 2)), 10)
    with pytest.raises(ValueError, match="dark"):
        mx.transport_from_scan(np.zeros((3, 2, 2)), dark=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="power of two"):
        mx.hadamard_matrix(12)


def test_per_pixel_noise_follows_shot_noise():
    # Bright camera pixels are noisier (shot noise in every multiplexed image); the
    # per-pixel estimate sees it, so its threshold keeps noise out of bright rows.
    rng = np.random.default_rng(0)
    h, w, p = 4, 50, 63
    dense = np.zeros((h * w, p), dtype=np.float32)
    dense[np.arange(h * w), rng.integers(0, p, h * w)] = 1.0
    level = np.where(np.arange(h * w) < 100, 20.0, 2000.0)  # dim and bright pixels
    pats = mx.multiplex_patterns(p).astype(np.float32)
    mean = (pats @ (dense * level[:, None]).T) + 10.0
    meas = (mean + rng.normal(0, 1, mean.shape) * np.sqrt(4 + mean)).reshape(-1, h, w)
    t, sig = mx.transport_from_multiplexed(meas, p, dark=np.full((h, w), 10.0), k=5)
    assert sig.shape == (h * w,)
    assert np.median(sig[100:]) > 5 * np.median(sig[:100])
    # Every row keeps its one true entry and (almost) no noise.
    nnz = np.diff(t.indptr)
    assert np.all(nnz >= 1) and nnz.mean() < 1.05
    # A scan's zero entries carry the dark noise only: one global estimate fits.
    _, sig_scan = mx.transport_from_scan(
        (dense * level[:, None]).T.reshape(p, h, w) + rng.normal(0, 3, (p, h, w)))
    assert sig_scan == pytest.approx(3, rel=0.1)
    # Noise from a camera model, per pixel (H, W).
    model = np.sqrt(4 + mean.mean(axis=0)).reshape(h, w)
    t2, sig2 = mx.transport_from_multiplexed(meas, p, dark=np.full((h, w), 10.0), k=5,
                                             noise_sigma=model)
    assert sig2.shape == (h * w,) and np.diff(t2.indptr).mean() < 1.05

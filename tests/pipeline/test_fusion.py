"""pipeline.fusion: noise learning, indicator, selective and SNR-weighted fusion (Eq. 6.32-6.39).

Synthetic C-channel images of known geometry: a dark background, one
reflection band per channel at a different place (the noise component), and
defects whose scattered light reaches the camera in a known set of channels
(the signal component).
"""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import fusion
from pipeline.metrics import cnr

C, H, W = 4, 40, 48
BG, REFL = 2.0, 200.0


def _noise_component() -> np.ndarray:
    """Each channel: a vertical reflection band 6 px wide, at column 4 + 11 c."""
    mu = np.full((C, H, W), BG, np.float32)
    for c in range(C):
        mu[c, :, 4 + 11 * c : 10 + 11 * c] = REFL
    return mu


def _part(rng, *, defects=(), sensor_sigma=0.5) -> np.ndarray:
    """One part's C-channel image: noise component (with part-to-part gain) + defects + noise."""
    g = _noise_component() * rng.uniform(0.97, 1.03, size=(C, 1, 1)).astype(np.float32)
    for (r, col, radius), amplitudes in defects:
        yy, xx = np.mgrid[0:H, 0:W]
        disk = (yy - r) ** 2 + (xx - col) ** 2 <= radius**2
        for c, a in enumerate(amplitudes):
            g[c][disk] += a
    return g + rng.normal(0.0, sensor_sigma, g.shape).astype(np.float32)


def test_learn_noise_rejects_a_defect_in_one_of_three_good_parts():
    rng = np.random.default_rng(0)
    dust = ((20, 24, 2), (0, 0, 0, 300.0))  # dust in channel 3, outside every band
    good = np.stack([_part(rng), _part(rng, defects=[dust]), _part(rng)])
    est = fusion.learn_noise(good, k=4.0)
    assert est.mean.shape == (C, H, W) and est.mean.dtype == np.float32
    # Without rejection the dust would add 300/3 = 100 to mu_hat there.
    assert abs(float(est.mean[3, 20, 24]) - BG) < 2.0
    naive = good.mean(axis=0)
    assert naive[3, 20, 24] > 90
    assert int(est.kept[3, 20, 24]) == 2
    # Elsewhere nothing (or almost nothing) is rejected: mu_hat is the plain mean.
    assert est.rejected_fraction < 0.01
    far = np.s_[:, :, :2]
    np.testing.assert_allclose(est.mean[far], naive[far], atol=1.5)
    # Reflection bands keep their learned level (part-to-part gain is not an outlier).
    np.testing.assert_allclose(est.mean[0, :, 5], REFL, rtol=0.03)


def test_learn_noise_identical_parts_keep_every_sample():
    good = np.repeat(_noise_component()[None], 3, axis=0)
    est = fusion.learn_noise(good)
    np.testing.assert_array_equal(est.mean, _noise_component())
    assert (est.kept == 3).all() and est.rejected_fraction == 0.0


def test_indicator_marks_bands_and_guard_grows_them():
    mu = _noise_component()
    v = fusion.noise_indicator(mu, 50.0)
    assert v.dtype == bool and v.shape == (C, H, W)
    for c in range(C):
        band = np.zeros(W, bool)
        band[4 + 11 * c : 10 + 11 * c] = True
        np.testing.assert_array_equal(v[c, 7], ~band)
    g2 = fusion.noise_indicator(mu, 50.0, guard_px=2)
    assert (~g2[0, 7]).sum() == 6 + 4  # two more columns each side
    assert (g2 <= v).all()
    per_channel = fusion.noise_indicator(mu, [50.0, 50.0, 50.0, 1000.0])
    assert per_channel[3].all() and not per_channel[0].all()


def test_selective_fusion_removes_reflections_and_keeps_defect_in_a_band():
    rng = np.random.default_rng(1)
    good = np.stack([_part(rng) for _ in range(3)])
    est = fusion.learn_noise(good)
    v = fusion.noise_indicator(est.mean, 50.0)
    # A scratch inside channel 0's band (col 7): channel 0 is blind there.
    defect = ((20, 7, 2), (0.0, 40.0, 40.0, 40.0))
    g = _part(rng, defects=[defect])
    fused = fusion.fuse_noise_selective(g, v)
    yy, xx = np.mgrid[0:H, 0:W]
    dmask = (yy - 20) ** 2 + (xx - 7) ** 2 <= 4
    bg = ~((yy - 20) ** 2 + (xx - 7) ** 2 <= 64)
    all_on = g.sum(axis=0)  # every source at once (the conventional dark field)
    assert cnr(fused, dmask, bg) > 10 * cnr(all_on, dmask, bg)
    # The reflections are gone: the fused background is flat at the dark level.
    assert float(np.abs(fused[bg] - BG).max()) < 5.0


def test_fuse_matches_numpy_reference_and_dtypes_agree():
    rng = np.random.default_rng(2)
    g16 = rng.integers(0, 4096, size=(C, H, W), dtype=np.uint16)
    w = rng.random((C, H, W)).astype(np.float32)
    w /= w.sum(axis=0, keepdims=True)
    ref = (g16.astype(np.float64) * w).sum(axis=0)
    np.testing.assert_allclose(fusion.fuse(g16, w), ref, rtol=1e-5)
    base = fusion.fuse(g16, w)
    np.testing.assert_allclose(fusion.fuse(g16.astype(np.float32), w), base, rtol=1e-6)
    np.testing.assert_allclose(fusion.fuse(g16.astype(np.float64), w), base, rtol=1e-6)


def test_weights_are_zero_where_no_channel_is_usable():
    v = np.zeros((C, H, W), bool)
    v[:, :, 10:] = True
    w = fusion.selective_weights(v)
    assert not w[:, :, :10].any()
    np.testing.assert_allclose(w[:, :, 10:].sum(axis=0), 1.0, rtol=1e-6)
    fused = fusion.fuse(np.full((C, H, W), 7.0, np.float32), w)
    assert not fused[:, :10].any() and np.allclose(fused[:, 10:], 7.0)


def _grid_supports(step=8, start=4):
    rr, cc = np.mgrid[start:H:step, start:W:step]
    return np.column_stack([rr.ravel(), cc.ravel()]).astype(float)


def test_interpolate_supports_reproduces_a_plane_exactly():
    s = _grid_supports()
    vals = np.column_stack([2.0 * s[:, 0] + 0.5 * s[:, 1], np.full(len(s), 3.0)])
    out = fusion.interpolate_supports(vals, s, (H, W))
    assert out.shape == (2, H, W)
    rr, cc = np.mgrid[0:H, 0:W]
    inside = (rr >= 4) & (rr <= 36) & (cc >= 4) & (cc <= 44)
    np.testing.assert_allclose(out[0][inside], (2.0 * rr + 0.5 * cc)[inside], rtol=1e-5)
    np.testing.assert_allclose(out[1], 3.0)
    # Outside the hull: the nearest support's value.
    assert out[0, 0, 0] == pytest.approx(2.0 * 4 + 0.5 * 4)


def _signal_sample(rng, supports, amplitudes_for):
    g = _part(rng)
    yy, xx = np.mgrid[0:H, 0:W]
    for r, col in supports:
        disk = (yy - r) ** 2 + (xx - col) ** 2 <= 1.5**2
        for c, a in enumerate(amplitudes_for(r, col)):
            g[c][disk] += a
    return g


def test_snr_at_supports_ranks_the_channel_that_sees_the_defects():
    rng = np.random.default_rng(3)
    est = fusion.learn_noise(np.stack([_part(rng) for _ in range(3)]))
    s = _grid_supports()
    sample = _signal_sample(rng, s, lambda r, c: (5.0, 5.0, 80.0, 5.0))
    snr = fusion.snr_at_supports(sample, est.mean, s, signal_radius_px=1.5, noise_radius_px=3)
    assert snr.shape == (len(s), C)
    assert (snr >= 0).all()
    # Away from any band channel 2 sees ~16x the signal of the others.
    in_band = [any(3 + 11 * k <= c <= 11 + 11 * k for k in range(C)) for _, c in s]
    free = [i for i, b in enumerate(in_band) if not b]
    assert free
    ratio = snr[free, 2] / snr[free][:, [0, 1, 3]].max(axis=1)
    assert (ratio > 8).all()
    with pytest.raises(ValueError, match="noise_floor"):
        fusion.snr_at_supports(sample, est.mean, s, signal_radius_px=1.5, noise_radius_px=3,
                               noise_floor=0.0)


def test_snr_fusion_keeps_a_defect_seen_by_few_channels_that_selective_fusion_dilutes():
    """Thesis test object 3: bubbles visible in one channel of four."""
    rng = np.random.default_rng(4)
    est = fusion.learn_noise(np.stack([_part(rng) for _ in range(3)]))
    v = fusion.noise_indicator(est.mean, 50.0)
    s = _grid_supports()
    # The sample shows where each channel is sensitive: channel 1 everywhere here.
    sample = _signal_sample(rng, s, lambda r, c: (3.0, 60.0, 3.0, 3.0))
    snr = fusion.snr_at_supports(sample, est.mean, s, signal_radius_px=1.5, noise_radius_px=3)
    snr_map = fusion.interpolate_supports(snr, s, (H, W))
    bubble = ((30, 24, 1), (0.0, 12.0, 0.0, 0.0))  # small, channel 1 only
    g = _part(rng, defects=[bubble])
    yy, xx = np.mgrid[0:H, 0:W]
    dmask = (yy - 30) ** 2 + (xx - 24) ** 2 <= 1
    ring = ((yy - 30) ** 2 + (xx - 24) ** 2 > 9) & ((yy - 30) ** 2 + (xx - 24) ** 2 <= 100)
    bg = ring & (v.sum(axis=0) == C)  # background where all channels are used (no band edges)
    c_sel = cnr(fusion.fuse_noise_selective(g, v), dmask, bg)
    c_snr = cnr(fusion.fuse_snr_weighted(g, snr_map, v), dmask, bg)
    assert c_snr > 1.5 * c_sel, (c_snr, c_sel)
    assert c_snr > 3.0  # seen (Rose criterion); a 4-channel mean leaves it near the noise


def test_shift_channels_moves_content_and_keeps_bool():
    v = fusion.noise_indicator(_noise_component(), 50.0)
    sh = fusion.shift_channels(v, (0, 3))
    assert sh.dtype == bool
    np.testing.assert_array_equal(sh[0, :, 7:13], v[0, :, 4:10])
    mu = fusion.shift_channels(_noise_component(), (2.0, 0.0))
    np.testing.assert_allclose(mu[:, 2:], _noise_component()[:, :-2])


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: fusion.learn_noise(np.zeros((3, 4, 4))), "4 dimensions"),
        (lambda: fusion.learn_noise(np.zeros((3, 1, 4, 4)), k=0), "positive"),
        (lambda: fusion.learn_noise(np.full((2, 1, 2, 2), np.nan)), "NaN"),
        (lambda: fusion.noise_indicator(np.zeros((2, 3, 3)), [1.0]), "threshold"),
        (lambda: fusion.noise_indicator(np.zeros((2, 3, 3)), 1.0, guard_px=-1), "guard_px"),
        (lambda: fusion.selective_weights(np.zeros((2, 3, 3))), "bool"),
        (lambda: fusion.fuse(np.zeros((2, 3, 3)), np.zeros((3, 3, 3))), "one shape"),
        (lambda: fusion.snr_weights(-np.ones((1, 2, 2)), np.ones((1, 2, 2), bool)), ">= 0"),
        (lambda: fusion.interpolate_supports(np.ones((1, 1)), [[50.0, 0.0]], (4, 4)), "outside"),
        (lambda: fusion.snr_at_supports(np.zeros((1, 4, 4)), np.zeros((1, 4, 4)), [[1, 1]],
                                        signal_radius_px=0, noise_radius_px=1), "radius"),
        (lambda: fusion.shift_channels(np.zeros((1, 2, 2)), (np.inf, 0)), "finite"),
        (lambda: fusion.fuse(np.zeros((300, 1, 1)), np.zeros((300, 1, 1))), "at most"),
    ],
)
def test_validation(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_packed_weights_give_the_float_result_to_a_fraction_of_a_count():
    rng = np.random.default_rng(5)
    g16 = rng.integers(0, 4096, size=(C, H, W), dtype=np.uint16)
    w = fusion.snr_weights(rng.random((C, H, W)), rng.random((C, H, W)) > 0.3)
    packed = fusion.pack_weights(w)
    assert packed.dtype == np.uint16
    np.testing.assert_allclose(fusion.fuse(g16, packed), fusion.fuse(g16, w), atol=0.2)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        fusion.pack_weights(np.full((1, 2, 2), 2.0))

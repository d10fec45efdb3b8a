"""pipeline.distances: CMD three ways, EMD against POT, Euclidean, criteria of Sec. 6.1."""

from __future__ import annotations

import numpy as np
import ot
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pipeline.distances import cmd, cmd_factor, cmd_reference, emd, euclidean, fastcmd

SHAPES = [(1, 1), (3, 3), (9, 9), (10, 7), (16, 16)]
PROPS = settings(max_examples=25, deadline=None, derandomize=True)


def delta(j: int, k: int, shape=(9, 9), mass: float = 1.0) -> np.ndarray:
    out = np.zeros(shape)
    out[j, k] = mass
    return out


def histograms(kind: str, shape, rng) -> tuple[np.ndarray, np.ndarray]:
    if kind == "random":
        return rng.random(shape), rng.random(shape)
    if kind == "peaky":
        # One dominant bin on a faint background, peaks at different places.
        f = rng.random(shape) ** 12
        h = rng.random(shape) ** 12
        f[rng.integers(shape[0]), rng.integers(shape[1])] += 5.0
        h[rng.integers(shape[0]), rng.integers(shape[1])] += 4.0
        return f, h
    # Unnormalised: raw 12-bit-like counts with different totals.
    return rng.integers(0, 4096, shape).astype(float), 3.0 * rng.integers(0, 4096, shape)


def l1_cost(shape) -> np.ndarray:
    j, k = np.mgrid[0 : shape[0], 0 : shape[1]]
    pos = np.stack([j.ravel(), k.ravel()], 1)
    return np.abs(pos[:, None, :] - pos[None, :, :]).sum(-1).astype(float)


# --- CMD ---------------------------------------------------------------------------


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("kind", ["random", "peaky", "unnormalised"])
def test_cmd_equals_reference_and_fastcmd(shape, kind):
    rng = np.random.default_rng(0)
    for _ in range(3):
        f, h = histograms(kind, shape, rng)
        ref = cmd_reference(f, h)
        assert ref > 0
        assert cmd(f, h) == pytest.approx(ref, rel=1e-9)
        assert fastcmd(f, h) == pytest.approx(ref, rel=1e-9)


def test_cmd_check_values_from_architecture():
    assert cmd(delta(4, 4), delta(4, 5)) == pytest.approx(41, abs=1e-12)
    assert cmd(delta(4, 4), delta(4, 8)) == pytest.approx(172, abs=1e-12)
    assert cmd(delta(4, 4), delta(4, 4, mass=2.0)) == pytest.approx(570, abs=1e-12)
    for fn in (cmd_reference, fastcmd):
        assert fn(delta(4, 4), delta(4, 5)) == 41
        assert fn(delta(4, 4), delta(4, 8)) == 172
        assert fn(delta(4, 4), delta(4, 4, mass=2.0)) == 570


def test_cmd_quadratic_form_matches():
    rng = np.random.default_rng(0)
    for shape in [(3, 3), (9, 9), (10, 7)]:
        f, h = rng.random(shape), rng.random(shape)
        w = cmd_factor(*shape)
        assert np.sum(((f - h).ravel() @ w) ** 2) == pytest.approx(cmd(f, h), rel=1e-12)
    assert not cmd_factor(9, 9).flags.writeable
    assert cmd_factor(9, 9) is cmd_factor(9, 9)  # factored once per grid
    assert cmd_factor(3, 3, np.float32).dtype == np.float32
    assert cmd_factor(3, 3, np.float32) is cmd_factor(3, 3, np.float32)
    with pytest.raises(ValueError, match="float64 or float32"):
        cmd_factor(3, 3, np.int32)
    with pytest.raises(ValueError, match="positive integers"):
        cmd_factor(0, 3)


def test_cmd_accepts_integer_and_float32_inputs():
    rng = np.random.default_rng(0)
    f = rng.integers(0, 4096, (9, 9)).astype(np.uint16)
    h = rng.integers(0, 4096, (9, 9)).astype(np.uint16)
    expected = cmd(f.astype(float), h.astype(float))
    assert cmd(f, h) == pytest.approx(expected, rel=1e-12)  # no uint16 wrap-around in f - h
    assert cmd(f.astype(np.float32), h.astype(np.float32)) == pytest.approx(expected, rel=1e-9)


# --- EMD ---------------------------------------------------------------------------


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("kind", ["random", "peaky", "unnormalised", "sparse"])
def test_emd_equals_pot(shape, kind):
    rng = np.random.default_rng(0)
    cost = l1_cost(shape)
    for _ in range(3):
        if kind == "sparse":
            f = (rng.random(shape) < 0.15).astype(float)
            h = (rng.random(shape) < 0.15).astype(float)
            f.flat[0] += 1.0
            h.flat[-1] += 1.0
        else:
            f, h = histograms(kind, shape, rng)
        ref = ot.emd2(f.ravel() / f.sum(), h.ravel() / h.sum(), cost)
        assert emd(f, h) == pytest.approx(ref, rel=1e-9, abs=1e-12)


def test_emd_dirac_anchors():
    assert emd(delta(3, 3), delta(4, 5)) == pytest.approx(3.0, abs=1e-12)
    assert emd(delta(0, 0), delta(8, 8)) == pytest.approx(16.0, abs=1e-12)
    assert emd(delta(4, 4), delta(4, 4)) == 0.0
    # Half the mass moves one bin: 0.5.
    two = delta(4, 4) + delta(4, 5)
    assert emd(two, delta(4, 4)) == pytest.approx(0.5, abs=1e-12)


def _emd_1d(p: np.ndarray, q: np.ndarray) -> float:
    return float(np.abs(np.cumsum(p - q)).sum())


def test_emd_at_least_sum_of_marginal_emds():
    rng = np.random.default_rng(0)
    for _ in range(20):
        f, h = rng.random((9, 9)) ** 4, rng.random((9, 9)) ** 4
        fn, hn = f / f.sum(), h / h.sum()
        bound = _emd_1d(fn.sum(1), hn.sum(1)) + _emd_1d(fn.sum(0), hn.sum(0))
        assert emd(f, h) >= bound - 1e-12


def test_emd_ignores_intensity_scaling():
    # Criterion 3 is "not met" by the EMD (Sec. 6.1.1.2): normalisation removes it.
    rng = np.random.default_rng(0)
    f, h = rng.random((9, 9)), rng.random((9, 9))
    assert emd(f, 7.5 * f) == pytest.approx(0.0, abs=1e-12)
    assert emd(3.0 * f, h) == pytest.approx(emd(f, h), rel=1e-12)


def test_emd_rejects_empty_and_negative_histograms():
    with pytest.raises(ValueError, match="sums to"):
        emd(np.zeros((3, 3)), delta(1, 1, (3, 3)))
    with pytest.raises(ValueError, match="negative"):
        emd(-delta(1, 1, (3, 3)), delta(1, 1, (3, 3)))


# --- Euclidean ---------------------------------------------------------------------


def test_euclidean_is_eq_6_20():
    rng = np.random.default_rng(0)
    f, h = rng.random((9, 9)), rng.random((9, 9))
    assert euclidean(f, h) == pytest.approx(np.sqrt(((f - h) ** 2).sum()), rel=1e-12)
    assert euclidean(delta(4, 4), delta(0, 0)) == pytest.approx(np.sqrt(2))


# --- validation --------------------------------------------------------------------


@pytest.mark.parametrize("fn", [cmd, cmd_reference, fastcmd, emd, euclidean])
def test_validation(fn):
    good = np.ones((3, 3))
    with pytest.raises(ValueError, match="same shape"):
        fn(good, np.ones((3, 4)))
    with pytest.raises(ValueError, match="2 dimensions"):
        fn(np.ones(9), np.ones(9))
    with pytest.raises(ValueError, match="NaN"):
        fn(np.full((3, 3), np.nan), good)
    with pytest.raises(ValueError, match="dtype"):
        fn(good.astype(complex), good)
    with pytest.raises(ValueError, match="at least 1"):
        fn(np.ones((0, 3)), np.ones((0, 3)))


# --- criteria of Sec. 6.1 (hypothesis) ---------------------------------------------

hist9 = arrays(np.float64, (9, 9), elements=st.floats(0.0, 1.0, allow_subnormal=False))
positions = st.tuples(st.integers(0, 8), st.integers(0, 8))


@PROPS
@given(f=hist9, h=hist9)
def test_symmetry_and_identity(f, h):
    assert cmd(f, h) == pytest.approx(cmd(h, f), rel=1e-12, abs=1e-12)
    assert cmd(f, f) == 0.0
    assert euclidean(f, h) == pytest.approx(euclidean(h, f))
    if f.sum() > 0 and h.sum() > 0:
        assert emd(f, h) == pytest.approx(emd(h, f), rel=1e-9, abs=1e-12)
        assert emd(f, f) == pytest.approx(0.0, abs=1e-12)


@PROPS
@given(f=hist9, scale=st.floats(1.05, 10.0))
def test_cmd_grows_with_intensity_difference(f, scale):
    # Criterion 3: a pure intensity change gives a CMD proportional to (scale - 1)^2.
    if f.sum() < 1e-3:
        return
    base = cmd(f, 2.0 * f)
    assert base > 0
    assert cmd(f, scale * f) == pytest.approx(base * (scale - 1.0) ** 2, rel=1e-9)
    assert cmd(f, (scale + 1.0) * f) > cmd(f, scale * f)


def _shifted(j: int, k: int, by: int) -> np.ndarray | None:
    """delta moved by ``by`` columns in whichever direction fits the 9 x 9 grid."""
    if k + by <= 8:
        return delta(j, k + by)
    if k - by >= 0:
        return delta(j, k - by)
    return None


@PROPS
@given(p=positions, small=st.integers(1, 2), large=st.integers(3, 8))
def test_small_shift_less_than_large_shift(p, small, large):
    # Criteria 1 and 4: the distance grows with the peak shift.
    j, k = p
    near, far = _shifted(j, k, small), _shifted(j, k, large)
    assume(near is not None and far is not None)
    origin = delta(j, k)
    assert cmd(origin, near) < cmd(origin, far)
    assert emd(origin, near) == pytest.approx(small)
    assert emd(origin, far) == pytest.approx(large)


@PROPS
@given(
    p=positions,
    noise=arrays(np.float64, (9, 9), elements=st.floats(0.8, 1.2, allow_subnormal=False)),
)
def test_broad_distribution_beats_shift_by_one(p, noise):
    # Criterion 2: a peak next to a broad distribution "lacking a distinct peak"
    # (light spread over the angular domain, same total) differs more than the
    # same peak moved by one bin.
    j, k = p
    origin = delta(j, k)
    shifted = _shifted(j, k, 1)
    broad = noise / noise.sum()
    assert cmd(origin, broad) > cmd(origin, shifted)
    assert emd(origin, broad) > emd(origin, shifted)


@pytest.mark.parametrize("shape", [(3, 3), (9, 9), (16, 16), (1, 40)])
def test_emd_terminates_and_is_exact_on_degenerate_histograms(shape):
    # Inputs that stress the solver's float thresholds (issue 16: a full-suite sweep
    # reported an EMD call that did not return): near-equal histograms whose differences
    # sit at the 1e-14 dust level, 16-bit spikes on a floor of single counts, many
    # exactly tied supplies. Every call must end, finite, and agree with POT.
    rng = np.random.default_rng(16)
    cost = l1_cost(shape)
    for trial in range(40):
        f = rng.integers(0, 3, shape).astype(float) + 1.0
        kind = trial % 4
        if kind == 0:
            h = f * (1.0 + rng.normal(0, 1e-13, shape))
        elif kind == 1:
            f.flat[rng.integers(f.size)] = 65535.0
            h = rng.integers(0, 3, shape).astype(float) + 1.0
            h.flat[rng.integers(h.size)] = 65535.0
        elif kind == 2:
            h = np.roll(f, 1) + (rng.random(shape) < 0.5)
        else:
            f = (rng.random(shape) < 0.3) * 4095.0 + 1.0
            h = np.flip(f) + 1e-9 * rng.random(shape)
        got = emd(f, h)
        ref = ot.emd2(f.ravel() / f.sum(), h.ravel() / h.sum(), cost)
        assert np.isfinite(got)
        assert got == pytest.approx(ref, rel=1e-7, abs=1e-9)

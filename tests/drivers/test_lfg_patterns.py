"""Stripe patterns: the one formula the LFG app, the simulator and the decoders share."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.lfg.patterns import (
    decode_bits,
    gray_decode,
    gray_encode,
    n_bits,
    stripe_code,
    stripe_pattern,
)


@pytest.mark.parametrize(
    ("length", "bits"), [(1, 1), (2, 1), (3, 2), (1024, 10), (1025, 11), (1920, 11), (2160, 12)]
)
def test_n_bits_is_ceil_log2(length, bits):
    assert n_bits(length) == bits


def test_known_profiles_msb_first():
    # Binary codes of 0..7; bit 0 is the MSB as bin(u)_1 in Algorithm 3.1.
    assert stripe_code(8, kind="binary", bit=0).astype(int).tolist() == [0, 0, 0, 0, 1, 1, 1, 1]
    assert stripe_code(8, kind="binary", bit=2).astype(int).tolist() == [0, 1, 0, 1, 0, 1, 0, 1]
    # Gray codes of 0..7 are 0 1 3 2 6 7 5 4.
    assert stripe_code(8, kind="gray", bit=0).astype(int).tolist() == [0, 0, 0, 0, 1, 1, 1, 1]
    assert stripe_code(8, kind="gray", bit=1).astype(int).tolist() == [0, 0, 1, 1, 1, 1, 0, 0]
    assert stripe_code(8, kind="gray", bit=2).astype(int).tolist() == [0, 1, 1, 0, 0, 1, 1, 0]


def test_gray_code_neighbours_differ_in_one_bit_and_decode_inverts():
    c = np.arange(5000, dtype=np.int64)
    g = gray_encode(c)
    diff = g[1:] ^ g[:-1]
    assert np.all((diff & (diff - 1)) == 0) and np.all(diff > 0)
    assert np.array_equal(gray_decode(g), c)


@pytest.mark.parametrize("kind", ["binary", "gray"])
@pytest.mark.parametrize("display", [(1, 1), (7, 13), (37, 50), (64, 32)])
def test_patterns_decode_to_the_coordinates(kind, display):
    v_len, u_len = display
    for axis, length in (("u", u_len), ("v", v_len)):
        planes = np.stack(
            [stripe_pattern(display, kind=kind, axis=axis, bit=b) for b in range(n_bits(length))]
        )
        coords = decode_bits(planes, kind=kind)
        expect = np.broadcast_to(
            np.arange(u_len)[None, :] if axis == "u" else np.arange(v_len)[:, None], display
        )
        assert np.array_equal(coords, expect)


def test_inverted_is_the_complement_and_axis_orientation():
    p = stripe_pattern((6, 10), kind="gray", axis="u", bit=1)
    q = stripe_pattern((6, 10), kind="gray", axis="u", bit=1, inverted=True)
    assert np.array_equal(p, ~q)
    assert np.all(p == p[0:1, :])  # u-stripes are constant down each column
    r = stripe_pattern((6, 10), kind="binary", axis="v", bit=0)
    assert np.all(r == r[:, 0:1]) and r[:, 0].astype(int).tolist() == [0, 0, 0, 0, 1, 1]
    p[0, 0] = not p[0, 0]  # the result is writable and owns its memory


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"kind": "sine", "axis": "u", "bit": 0}, "kind"),
        ({"kind": "gray", "axis": "x", "bit": 0}, "axis"),
        ({"kind": "gray", "axis": "u", "bit": 4}, "bit 4 is outside 0..3"),
        ({"kind": "gray", "axis": "u", "bit": -1}, "outside"),
    ],
)
def test_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        stripe_pattern((10, 10), **kwargs)


def test_validation_of_lengths_and_bits():
    with pytest.raises(ValueError, match=">= 1"):
        n_bits(0)
    with pytest.raises(ValueError, match="shape"):
        decode_bits(np.zeros((0, 3), dtype=bool), kind="gray")
    with pytest.raises(ValueError, match="integers"):
        gray_encode(np.array([0.5]))

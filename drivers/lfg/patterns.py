"""Coded stripe patterns of the light-field generator: the one definition.

The calibration of the generator (thesis 3.2, Algorithm 3.1) shows a series of
stripe patterns that encode, bit by bit, the ``u`` (column) or ``v`` (row)
coordinate of every display pixel; a telecentric camera decodes which pixel it
sees. The display app draws these patterns itself from a tiny ``SET_PATTERN``
request, the simulator draws them from the same request, and the camera methods
decode them, so all three must agree on one formula. This module is that
formula, pure numpy, used by the codec, the device and ``sim.devices.lfg``.

The formula (the pipeline re-implements it, because ``pipeline`` never imports
``drivers``; keep ``drivers/lfg/PROTOCOL.md`` in step with this docstring):

- Coordinates are 0-based: ``u = 0 .. U-1`` along a row (columns), ``v = 0 ..
  V-1`` down the display (rows). (The thesis counts from 1; 0-based keeps the
  code of pixel 0 all zeros.)
- ``n_bits(L) = max(1, ceil(log2(L)))`` bits encode a coordinate of an axis of
  length ``L`` (``(L - 1).bit_length()``, at least 1).
- ``bit`` counts from the most significant bit, as ``bin(u)_i`` in Algorithm
  3.1 does (``bit = i - 1``): ``bit = 0`` is the coarsest stripe (one edge in
  the middle of the display), ``bit = n_bits - 1`` the finest.
- The code of coordinate ``c`` is ``c`` itself (``kind="binary"``) or its
  reflected Gray code ``c ^ (c >> 1)`` (``kind="gray"``). Gray codes change in
  one bit between neighbouring pixels, so a camera pixel that straddles a
  stripe edge is wrong by at most one position, not by a power of two.
- A pixel is lit in pattern ``(kind, axis, bit)`` when bit ``n_bits - 1 - bit``
  of its code is 1; ``inverted=True`` lights the complement. Showing each
  pattern and its complement lets a decoder threshold ``g > g_inverted``
  instead of a fixed ``t``, which is robust to uneven transmission.
- Decoding: collect the ``n_bits`` decided bits MSB first into an integer
  ``b``; for binary ``c = b``; for Gray ``c = b ^ (b >> 1) ^ (b >> 2) ^ ...``
  (prefix XOR from the most significant bit).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

__all__ = [
    "AXES",
    "KINDS",
    "decode_bits",
    "gray_decode",
    "gray_encode",
    "n_bits",
    "stripe_code",
    "stripe_pattern",
]

KINDS = ("binary", "gray")
AXES = ("u", "v")

PatternKind = Literal["binary", "gray"]
Axis = Literal["u", "v"]


def n_bits(length: int) -> int:
    """Number of stripe patterns that encode a coordinate ``0 .. length-1``.

    Parameters
    ----------
    length : int
        Number of pixels along the axis (``U`` for ``"u"``, ``V`` for ``"v"``), ≥ 1.

    Returns
    -------
    int
        ``max(1, ceil(log2(length)))``.
    """
    length = int(length)
    if length < 1:
        raise ValueError(f"axis length must be >= 1, got {length}")
    return max(1, (length - 1).bit_length())


def gray_encode(c: np.ndarray) -> np.ndarray:
    """Reflected binary Gray code ``c ^ (c >> 1)`` of non-negative integers (any shape)."""
    c = np.asarray(c)
    if not np.issubdtype(c.dtype, np.integer):
        raise ValueError(f"gray_encode needs integers, got dtype {c.dtype}")
    return c ^ (c >> 1)


def gray_decode(g: np.ndarray) -> np.ndarray:
    """Inverse of :func:`gray_encode` (prefix XOR), for non-negative integers < 2**63."""
    g = np.asarray(g)
    if not np.issubdtype(g.dtype, np.integer):
        raise ValueError(f"gray_decode needs integers, got dtype {g.dtype}")
    c = g.copy()
    shift = 1
    # Doubling shifts compute the prefix XOR in log2(64) steps instead of 64.
    while shift < 64:
        c ^= c >> shift
        shift *= 2
    return c


def _check(kind: str, axis: str) -> None:
    if kind not in KINDS:
        raise ValueError(f"pattern kind must be one of {KINDS}, got {kind!r}")
    if axis not in AXES:
        raise ValueError(f"pattern axis must be one of {AXES}, got {axis!r}")


def stripe_code(length: int, *, kind: PatternKind, bit: int) -> np.ndarray:
    """One-dimensional stripe profile along an axis.

    Parameters
    ----------
    length : int
        Number of pixels along the axis.
    kind : {"binary", "gray"}
        Plain binary or reflected Gray code.
    bit : int
        Bit index from the most significant bit, ``0 <= bit < n_bits(length)``.

    Returns
    -------
    ndarray of bool, shape (length,)
        True where the coordinate's code has that bit set.
    """
    _check(kind, "u")
    nb = n_bits(length)
    bit = int(bit)
    if not 0 <= bit < nb:
        raise ValueError(
            f"bit {bit} is outside 0..{nb - 1}: an axis of {length} pixels has {nb} code bits"
        )
    c = np.arange(int(length), dtype=np.int64)
    code = gray_encode(c) if kind == "gray" else c
    return ((code >> (nb - 1 - bit)) & 1).astype(bool)


def stripe_pattern(
    display: tuple[int, int],
    *,
    kind: PatternKind,
    axis: Axis,
    bit: int,
    inverted: bool = False,
) -> np.ndarray:
    """Stripe pattern for one bit of the ``u`` or ``v`` coordinate.

    Parameters
    ----------
    display : (V, U)
        Display size in pixels (rows, columns).
    kind : {"binary", "gray"}
        Plain binary or reflected Gray code.
    axis : {"u", "v"}
        ``"u"`` encodes the column index (stripes are vertical), ``"v"`` the row index.
    bit : int
        Bit index from the most significant bit, ``0 <= bit < n_bits(U or V)``.
    inverted : bool
        Return the complement.

    Returns
    -------
    ndarray of bool, shape (V, U)
        True where the pixel is lit.
    """
    _check(kind, axis)
    v_len, u_len = (int(x) for x in display)
    if v_len < 1 or u_len < 1:
        raise ValueError(f"display must be at least 1x1 pixels, got {display}")
    if axis == "u":
        profile = stripe_code(u_len, kind=kind, bit=bit)
        out = np.broadcast_to(profile[None, :], (v_len, u_len))
    else:
        profile = stripe_code(v_len, kind=kind, bit=bit)
        out = np.broadcast_to(profile[:, None], (v_len, u_len))
    return ~out if inverted else out.copy()


def decode_bits(bits: np.ndarray, *, kind: PatternKind) -> np.ndarray:
    """Coordinates from decided stripe bits (the reference decoder).

    Parameters
    ----------
    bits : ndarray of bool, shape (n_bits, ...)
        ``bits[i]`` is the decision for pattern ``bit = i`` (MSB first).
    kind : {"binary", "gray"}
        The code the patterns used.

    Returns
    -------
    ndarray of int64, shape (...)
        The decoded 0-based coordinate.
    """
    _check(kind, "u")
    bits = np.asarray(bits)
    if bits.ndim < 1 or bits.shape[0] < 1:
        raise ValueError(f"bits must have shape (n_bits, ...), got {bits.shape}")
    if bits.shape[0] > 62:
        raise ValueError(f"at most 62 code bits are supported, got {bits.shape[0]}")
    value = np.zeros(bits.shape[1:], dtype=np.int64)
    for plane in bits:
        value = (value << 1) | plane.astype(np.int64)
    return gray_decode(value) if kind == "gray" else value

"""Synthetic scanner beams for fast part-finder tests (5×5 bins).

A free-field beam puts 99 % of its power in the undeflected bin (the rest in its four
neighbours); a deflected beam puts it ``dk`` bins off along the x-tangent.
"""

from __future__ import annotations

import numpy as np

J = K = 5


def free_beam() -> np.ndarray:
    """The (J, K) histogram of an undeflected beam."""
    b = np.zeros((J, K))
    b[J // 2, K // 2] = 0.99
    for dj, dk in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        b[J // 2 + dj, K // 2 + dk] = 0.0025
    return b


def deflected_beam(dk: int) -> np.ndarray:
    """The (J, K) histogram of a beam deflected by ``dk`` bins along the x-tangent."""
    b = np.zeros((J, K))
    b[J // 2, K // 2 + dk] = 0.99
    return b

"""Seeded random scanner faults for soak runs."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from sim.chaos import arm_random_scanner_faults
from sim.devices.scanner import ScannerSimulator


def _sim():
    m = np.full((8, 8, 3, 3), 0.2, np.float32)
    return ScannerSimulator(lambda lines, points: SimpleNamespace(deflection_map=m), seed=0)


def _draws(seed: int, rate: float, n: int = 200):
    s = _sim()
    arm_random_scanner_faults(s, rate=rate, kinds=("error", "drop"), seed=seed)
    config = SimpleNamespace(lines=8)
    armed = []
    for _ in range(n):
        for cb in s._scan_start_callbacks:
            cb(None, config)
        armed.append([(f.kind, f.line) for f in s.faults.pending])
        s.faults.clear()
    return armed


def test_faults_are_seeded_at_the_given_rate():
    a, b, c = _draws(1, 0.1), _draws(1, 0.1), _draws(2, 0.1)
    assert a == b and a != c
    hits = sum(bool(x) for x in a)
    assert 8 <= hits <= 35  # 200 scans at 10 %
    assert all(k in ("error", "drop") and 0 <= line < 8 for x in a for k, line in x)
    assert not any(_draws(1, 0.0))


def test_fault_settings_validated():
    with pytest.raises(ValueError, match="rate"):
        arm_random_scanner_faults(_sim(), rate=1.5, kinds=("error",), seed=0)
    with pytest.raises(ValueError, match="not usable"):
        arm_random_scanner_faults(_sim(), rate=0.1, kinds=("stall",), seed=0)

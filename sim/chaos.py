"""Seeded random device faults for soak runs of a simulator-mode station.

:func:`arm_random_scanner_faults` makes the scanner simulator arm one fault (a kind of
``sim.devices.scanner.FAULT_KINDS``, on a random line) at the start of a scan with
probability ``rate``; the draws come from one seeded generator, so a soak run with the
same seed and the same sequence of scans meets the same faults.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sim.devices.scanner import FAULT_KINDS

__all__ = ["arm_random_scanner_faults"]


def arm_random_scanner_faults(scanner_sim: Any, *, rate: float, kinds: tuple[str, ...],
                              seed: int) -> None:
    """Register the fault draw on ``scanner_sim`` (a :class:`ScannerSimulator`).

    Raises
    ------
    ValueError
        ``rate`` outside 0..1, an unknown kind, or ``stall`` (it needs a duration).
    """
    if not 0.0 <= rate <= 1.0:
        raise ValueError(f"fault rate must be in 0..1, got {rate}")
    bad = [k for k in kinds if k not in FAULT_KINDS or k == "stall"]
    if bad or not kinds:
        raise ValueError(f"fault kinds {bad or kinds!r} not usable; choose from "
                         f"{', '.join(k for k in FAULT_KINDS if k != 'stall')}")
    rng = np.random.default_rng([seed, 0x50AC])

    def maybe_fault(render: Any, config: Any) -> None:
        if rng.random() < rate:
            kind = kinds[int(rng.integers(len(kinds)))]
            scanner_sim.faults.add(kind, line=int(rng.integers(max(1, config.lines))))

    scanner_sim.on_scan_start(maybe_fault)

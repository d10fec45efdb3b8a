"""Shared fixtures: the small test suite and its accuracy run (computed once per module)."""

from __future__ import annotations

from pathlib import Path

import pytest

from station.evaluation.suite import Suite, load_suite

SMALL_SUITE = Path(__file__).resolve().parent / "small_suite.yaml"


@pytest.fixture(scope="session")
def small_suite() -> Suite:
    return load_suite(SMALL_SUITE)


@pytest.fixture(scope="session")
def small_accuracy(small_suite):
    from station.evaluation.runner import run_accuracy

    return run_accuracy(small_suite)


def cnr_of(acc: dict, variant: str, part: str, defect: str) -> dict:
    """The per-defect record of ``variant`` for ``defect`` of ``part``."""
    row = next(r for r in acc["rows"] if r["variant"] == variant)
    p = next(p for p in row["parts"] if p["part"] == part)
    return next(d for d in p["defects"] if d["name"] == defect)

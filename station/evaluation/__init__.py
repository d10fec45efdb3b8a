"""Evaluation of the inspection methods: accuracy against speed, stability, the thesis side by side.

``station bench accuracy`` and ``station bench stability`` (and ``make bench`` in quick
mode) run a suite from ``config/bench/`` through the station's own method objects —
``process`` of :mod:`station.inspection.methods` and the common
:func:`station.inspection.decide.decide` —
and write JSON, a Markdown report and PNG charts (see ``docs/benchmarks.md``).

Modules: :mod:`~station.evaluation.suite` (the suite YAML), :mod:`~station.evaluation.acquire`
(acquisitions from renders with the devices' noise model, or through the simulated
devices), :mod:`~station.evaluation.runner` (accuracy, ROC), :mod:`~station.evaluation.stability`
(sweeps, breakdown points), :mod:`~station.evaluation.thesis` (the thesis's CNR tables),
:mod:`~station.evaluation.report` (Markdown, JSON), :mod:`~station.evaluation.charts`
(matplotlib, Agg) and :mod:`~station.evaluation.cli`.
"""

from __future__ import annotations

from station.evaluation.suite import Suite, load_suite

__all__ = ["Suite", "load_suite"]

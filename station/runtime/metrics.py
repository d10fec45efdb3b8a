"""Counters and histograms of the running station, rendered for ``GET /metrics``.

The job pipeline and the devices count into one :class:`Metrics`; the Prometheus text
reads the current state, the queue depth and the webhook senders it was given when the
station was wired.
"""

from __future__ import annotations

import asyncio
from collections.abc import Sequence
from typing import Any

import numpy as np

from station.line.webhooks import WebhookSender
from station.state import State, StateMachine
from station.store.durable import public_url

__all__ = ["Metrics"]


class Metrics:
    """Counters and histograms for ``/metrics`` (Prometheus text format)."""

    BUCKETS = (0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120)

    def __init__(self, sm: StateMachine, queue: asyncio.Queue[Any],
                 webhooks: Sequence[WebhookSender]) -> None:
        self._sm, self._queue, self._webhooks = sm, queue, webhooks
        self.jobs: dict[str, int] = {}
        self.verdicts: dict[str, int] = {}
        self.device_errors: dict[tuple[str, str], int] = {}
        #: NOK verdicts by cause: ``defects`` (the part) apart from ``acquisition_degraded``
        #: (the measurement, station.inspection.quality) and ``other`` (misplaced, …).
        self.rejects: dict[str, int] = {}
        self.cycle: dict[str, list[float]] = {}

    def observe(self, stage: str, seconds: float) -> None:
        self.cycle.setdefault(stage, []).append(seconds)
        if len(self.cycle[stage]) > 10_000:
            del self.cycle[stage][:5_000]

    def count_job(self, state: str, verdict: str | None) -> None:
        self.jobs[state] = self.jobs.get(state, 0) + 1
        if verdict:
            self.verdicts[verdict] = self.verdicts.get(verdict, 0) + 1

    def count_reject(self, decision: Any) -> None:
        """Count a NOK decision by its cause (see :attr:`rejects`)."""
        if getattr(decision, "verdict", None) != "NOK":
            return
        cause = ("acquisition_degraded" if getattr(decision, "degraded", False)
                 else "defects" if getattr(decision, "defects", None) else "other")
        self.rejects[cause] = self.rejects.get(cause, 0) + 1

    def count_device_error(self, device: str, code: str) -> None:
        self.device_errors[(device, code)] = self.device_errors.get((device, code), 0) + 1

    def render(self) -> str:
        lines = [
            "# HELP station_state Current OPC 40100 system state (1 = current).",
            "# TYPE station_state gauge",
        ]
        for s in State:
            lines.append(f'station_state{{state="{s.value}"}} {int(self._sm.state is s)}')
        lines += ["# HELP station_jobs_total Jobs by final result state.",
                  "# TYPE station_jobs_total counter"]
        for k, v in sorted(self.jobs.items()):
            lines.append(f'station_jobs_total{{result_state="{k}"}} {v}')
        lines += ["# HELP station_verdicts_total Completed jobs by verdict.",
                  "# TYPE station_verdicts_total counter"]
        for k, v in sorted(self.verdicts.items()):
            lines.append(f'station_verdicts_total{{verdict="{k}"}} {v}')
        lines += ["# HELP station_rejects_total NOK verdicts by cause (defects, "
                  "acquisition_degraded, other).", "# TYPE station_rejects_total counter"]
        for k, v in sorted(self.rejects.items()):
            lines.append(f'station_rejects_total{{cause="{k}"}} {v}')
        lines += ["# HELP station_device_errors_total Device errors by device and code.",
                  "# TYPE station_device_errors_total counter"]
        for (dev, code), v in sorted(self.device_errors.items()):
            lines.append(f'station_device_errors_total{{device="{dev}",code="{code}"}} {v}')
        lines += ["# HELP station_queue_depth Jobs waiting for acquisition.",
                  "# TYPE station_queue_depth gauge",
                  f"station_queue_depth {self._queue.qsize()}",
                  "# HELP station_webhook_deliveries_total Webhook deliveries since start "
                  "(delivered, or dead: given up; GET /api/v1/webhooks/deliveries).",
                  "# TYPE station_webhook_deliveries_total counter",
                  *(f'station_webhook_deliveries_total{{endpoint="{public_url(w.key)}",'
                    f'result="{r}"}} {n}'
                    for w in self._webhooks
                    for r, n in (("delivered", w.delivered), ("dead", w.failed))),
                  "# HELP station_cycle_seconds Per-job stage durations.",
                  "# TYPE station_cycle_seconds histogram"]
        for stage, values in sorted(self.cycle.items()):
            arr = np.asarray(values)
            for b in self.BUCKETS:
                lines.append(
                    f'station_cycle_seconds_bucket{{stage="{stage}",le="{b}"}} '
                    f"{int((arr <= b).sum())}"
                )
            lines.append(f'station_cycle_seconds_bucket{{stage="{stage}",le="+Inf"}} {arr.size}')
            lines.append(f'station_cycle_seconds_sum{{stage="{stage}"}} {float(arr.sum()):.6f}')
            lines.append(f'station_cycle_seconds_count{{stage="{stage}"}} {arr.size}')
        return "\n".join(lines) + "\n"

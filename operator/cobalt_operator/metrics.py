"""Prometheus metrics of the operator; labels are task and region only (never per user or session)."""

from __future__ import annotations

import contextlib

from prometheus_client import Counter, Gauge

DESIRED = Gauge("cobalt_operator_desired_workers", "Workers the policy wants for the pool",
                ["task", "region"])
WORKERS = Gauge("cobalt_operator_workers", "Worker replicas the pool runs now", ["task", "region"])
DECISIONS = Counter("cobalt_operator_scale_decisions_total",
                    "Policy evaluations by outcome (scale-up, scale-down, hold-delay, ...)",
                    ["task", "region", "reason"])


def forget(task: str, region: str) -> None:
    """Drop a deleted pool's series so dashboards stop showing it."""
    for gauge in (DESIRED, WORKERS):
        with contextlib.suppress(KeyError):
            gauge.remove(task, region)

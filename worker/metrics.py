"""Prometheus metrics of the worker: base units, labels task and region only."""

from prometheus_client import Counter, Gauge, Histogram

TICK_SECONDS = Histogram(
    "cobalt_worker_tick_seconds",
    "Wall time of one control tick (read, control, physics, publish)",
    ["task", "region"],
    buckets=(0.001, 0.0025, 0.005, 0.01, 0.015, 0.02, 0.03, 0.04, 0.05, 0.075, 0.1, 0.2, 0.5),
)
OVERRUNS = Counter(
    "cobalt_worker_tick_overruns_total", "Ticks that missed their deadline", ["task", "region"]
)
SLOTS_USED = Gauge("cobalt_worker_slots_used", "Slots holding a session", ["task", "region"])

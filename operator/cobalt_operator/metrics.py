"""Prometheus metrics of the operator; labels are task and region only (never per user or session).

The Kubernetes timer (handlers.scale) and the local pool of `cobalt up` (local.LocalWorkerPool) publish
the same series through `publish` and `count_errors`, so one dashboard and one set of alerts fit both.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from prometheus_client import CollectorRegistry, Counter, Gauge, start_http_server

from cobalt_operator.policy import REASONS, Decision, PoolSpec

DESIRED = Gauge("cobalt_operator_desired_workers", "Workers the policy wants for the pool",
                ["task", "region"])
WORKERS = Gauge("cobalt_operator_workers", "Worker replicas the pool asks for now (Deployment spec)",
                ["task", "region"])
RUNNING = Gauge("cobalt_operator_running_workers",
                "Worker pods Ready now (the Deployment's readyReplicas; Pending GPU pods are not)",
                ["task", "region"])
MAX_WORKERS = Gauge("cobalt_operator_max_workers", "The pool's maxWorkers", ["task", "region"])
FREE_SLOTS = Gauge("cobalt_operator_free_slots",
                   "Free slots on live, non-draining workers at the last evaluation", ["task", "region"])
DECISIONS = Counter("cobalt_operator_scale_decisions_total",
                    "Policy evaluations by outcome (scale-up, scale-down, hold-delay, ...)",
                    ["task", "region", "reason"])
ERRORS = Counter("cobalt_operator_reconcile_errors_total",
                 "Pool evaluations that failed (Redis or the Kubernetes API unreachable, ...)",
                 ["task", "region"])


def publish(task: str, region: str, decision: Decision, spec: PoolSpec, free_slots: int) -> None:
    """One evaluation's outcome."""
    DESIRED.labels(task, region).set(decision.desired)
    WORKERS.labels(task, region).set(decision.replicas)
    MAX_WORKERS.labels(task, region).set(spec.max_workers)
    FREE_SLOTS.labels(task, region).set(free_slots)
    for reason in REASONS:  # every outcome's series exists (at 0): increase() sees the first one
        DECISIONS.labels(task, region, reason)
    DECISIONS.labels(task, region, decision.reason).inc()


@contextlib.contextmanager
def count_errors(task: str, region: str) -> Iterator[None]:
    """Count a failed evaluation and let the error go on (kopf retries, `cobalt up` reports it)."""
    ERRORS.labels(task, region)  # the series exists at 0 before the first error
    try:
        yield
    except Exception:
        ERRORS.labels(task, region).inc()
        raise


def forget(task: str, region: str) -> None:
    """Drop a deleted pool's series so dashboards stop showing it."""
    for gauge in (DESIRED, WORKERS, RUNNING, MAX_WORKERS, FREE_SLOTS):
        with contextlib.suppress(KeyError):
            gauge.remove(task, region)


COLLECTORS = (DESIRED, WORKERS, RUNNING, MAX_WORKERS, FREE_SLOTS, DECISIONS, ERRORS)


def serve(port: int, host: str = "127.0.0.1") -> None:
    """Serve only the operator's series on host:port /metrics (a process that hosts other metrics too,
    such as `cobalt up`, exposes no one else's series as the operator's)."""
    registry = CollectorRegistry(auto_describe=True)
    for collector in COLLECTORS:
        registry.register(collector)
    start_http_server(port, addr=host, registry=registry)

"""The local autoscaler publishes the operator's series, and a failed evaluation is counted, not lost."""

from __future__ import annotations

import subprocess

import pytest
import redis
from prometheus_client import REGISTRY

from cobalt_operator.local import LocalWorkerPool
from protocol.keys import PoolKeys
from protocol.local import free_port


def sample(name: str, pool: PoolKeys, **extra: str) -> float | None:
    return REGISTRY.get_sample_value(name, {"task": pool.task, "region": pool.region, **extra})


def test_an_evaluation_that_cannot_reach_redis_is_counted_and_raised() -> None:
    pool = PoolKeys("metrics-test", "nowhere")
    unreachable = redis.Redis(port=free_port(), socket_connect_timeout=0.5)  # nothing listens there
    local = LocalWorkerPool(pool, unreachable, lambda: subprocess.Popen(["true"]), slots_per_worker=2)
    for expected in (1, 2):
        with pytest.raises(redis.ConnectionError):
            local.tick(0.0)
        assert sample("cobalt_operator_reconcile_errors_total", pool) == expected


def test_a_successful_evaluation_publishes_the_pool(redis_url: str) -> None:
    pool = PoolKeys("metrics-test", "here")
    spawned: list[subprocess.Popen[bytes]] = []

    def spawn() -> subprocess.Popen[bytes]:  # a process that registers no worker: the pool stays empty
        spawned.append(subprocess.Popen(["sleep", "30"]))
        return spawned[-1]

    local = LocalWorkerPool(pool, redis.Redis.from_url(redis_url), spawn, slots_per_worker=4,
                            min_workers=1, max_workers=3)
    try:
        decision = local.tick(0.0)
        assert decision.replicas == 1 and len(spawned) == 1
        assert sample("cobalt_operator_workers", pool) == 1
        assert sample("cobalt_operator_desired_workers", pool) == decision.desired
        assert sample("cobalt_operator_max_workers", pool) == 3
        assert sample("cobalt_operator_free_slots", pool) == 0  # no worker has registered a slot yet
        assert sample("cobalt_operator_scale_decisions_total", pool, reason=decision.reason) == 1
        assert sample("cobalt_operator_scale_decisions_total", pool, reason="scale-down") == 0  # exists
        assert sample("cobalt_operator_reconcile_errors_total", pool) == 0
    finally:
        local.stop_all()

"""LocalWorkerPool with real processes and a real Redis: fake workers that register and heartbeat."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import redis
from harness import eventually

from cobalt_operator.local import LocalWorkerPool
from protocol.keys import PoolKeys
from protocol.registry import PoolStatus, Registry

ROOT = Path(__file__).resolve().parents[2]
POOL = PoolKeys("lift", "local")

# A stand-in worker: registers its slots with its pid, heartbeats, dies on SIGTERM (the default).
FAKE_WORKER = """
import os, sys, time, redis
from protocol.keys import PoolKeys
from protocol.registry import Registry
url, task, region, slots = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
reg, pool, me = Registry(redis.Redis.from_url(url)), PoolKeys(task, region), f"w{os.getpid()}"
reg.register(pool, me, slots, 1000, {"pid": os.getpid(), "host": "test"})
while True:
    time.sleep(0.2)
    reg.heartbeat(pool, me, 1000)
"""


def spawner(url: str, slots: int) -> subprocess.Popen[bytes]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    args = [sys.executable, "-c", FAKE_WORKER, url, POOL.task, POOL.region, str(slots)]
    return subprocess.Popen(args, env=env)


def alive_workers(reg: Registry) -> list[str]:
    return [w.worker for w in reg.status(POOL).workers if w.alive]


def test_local_pool_spawns_on_demand_and_stops_only_idle_workers_after_the_delay(redis_url: str) -> None:
    r = redis.Redis.from_url(redis_url)
    reg = Registry(r)
    pool = LocalWorkerPool(POOL, r, lambda: spawner(redis_url, 2), slots_per_worker=2, min_workers=1,
                           max_workers=3, buffer=0, scale_down_delay_s=5.0, stop_timeout_s=5)
    try:
        assert pool.tick(0).reason == "scale-up" and len(pool.processes) == 1
        (first,) = eventually(lambda: alive_workers(reg), timeout=10)  # type: ignore[misc]
        assert reg.claim(POOL, "u1").worker == first
        assert reg.claim(POOL, "u2").worker == first
        assert reg.claim(POOL, "u3").status == "queued"  # more users than the first worker has slots
        d = pool.tick(1)
        assert (d.reason, d.replicas, len(pool.processes)) == ("scale-up", 2, 2)
        workers = eventually(lambda: len(ws := alive_workers(reg)) == 2 and ws, timeout=10)
        (second,) = set(workers) - {first}  # type: ignore[arg-type]
        third = reg.claim(POOL, "u3")
        assert (third.status, third.worker) == ("assigned", second)  # the extra user is assigned
        assert pool.tick(2).reason == "steady"

        # The first two users leave: `first` is idle, `second` still holds u3.
        reg.release(POOL, "u1")
        reg.release(POOL, "u2")
        assert pool.tick(3).reason == "hold-delay"
        assert pool.tick(7.9).reason == "hold-delay" and len(pool.processes) == 2
        first_proc = next(p for p in pool.processes if f"w{p.pid}" == first)
        d = pool.tick(8.1)
        assert (d.reason, d.replicas, d.drain) == ("scale-down", 1, (first,))
        assert r.sismember(POOL.draining, first)
        assert first_proc.wait(5) is not None  # stopped
        assert [f"w{p.pid}" for p in pool.processes] == [second]
        assert pool.processes[0].poll() is None  # the busy one keeps running...
        assert reg.claim(POOL, "u3").worker == second  # ...with its session
        time.sleep(1.2)  # the stopped worker's heartbeat lapses
        assert alive_workers(reg) == [second]
        assert pool.tick(20).reason in ("at-min", "steady")  # min_workers=1: never below
        assert len(pool.processes) == 1
    finally:
        procs = list(pool.processes)
        pool.stop_all()
    assert all(p.poll() is not None for p in procs)


def test_local_pool_replaces_a_crashed_worker(redis_url: str) -> None:
    r = redis.Redis.from_url(redis_url)
    pool = LocalWorkerPool(POOL, r, lambda: spawner(redis_url, 2), slots_per_worker=2, min_workers=1,
                           max_workers=2, scale_down_delay_s=60)
    try:
        pool.tick(0)
        pool.processes[0].kill()
        pool.processes[0].wait(5)
        d = pool.tick(1)
        assert d.reason == "scale-up" and len(pool.processes) == 1 and pool.processes[0].poll() is None
    finally:
        pool.stop_all()


def test_local_pool_never_stops_a_worker_that_took_a_session_while_it_decided(
    redis_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The drain race on `cobalt up`: the pool reads an idle spare worker, a session lands on it,
    then the pool drains. Drain-if-idle refuses, so that process is not signalled."""
    r = redis.Redis.from_url(redis_url)
    reg = Registry(r)
    pool = LocalWorkerPool(POOL, r, lambda: spawner(redis_url, 1), slots_per_worker=1, min_workers=1,
                           max_workers=3, scale_down_delay_s=0)
    try:
        pool.tick(0)
        reg.claim(POOL, "a")  # queued: no worker yet
        eventually(lambda: len(alive_workers(reg)) == 1, timeout=10)
        assert reg.claim(POOL, "a").status == "assigned"
        reg.claim(POOL, "b")
        assert pool.tick(1).replicas == 2  # b queued: a second worker
        eventually(lambda: len(alive_workers(reg)) == 2, timeout=10)
        reg.release(POOL, "b")  # b leaves before it is placed: the second worker is spare
        real_status = Registry.status
        late: list[str] = []

        def status_then_claim(self: Registry, p: PoolKeys) -> PoolStatus:
            seen = real_status(self, p)
            if not late:
                late.append(Registry(redis.Redis.from_url(redis_url)).claim(p, "late").worker)
            return seen

        monkeypatch.setattr(Registry, "status", status_then_claim)
        d = pool.tick(2)
        assert late and (d.replicas, d.drain, d.reason) == (2, (), "hold-busy")
        assert len(pool.processes) == 2 and all(p.poll() is None for p in pool.processes)
        assert not r.smembers(POOL.draining)
        assert {c.worker for c in (reg.claim(POOL, "a"), reg.claim(POOL, "late"))} == set(alive_workers(reg))
    finally:
        pool.stop_all()

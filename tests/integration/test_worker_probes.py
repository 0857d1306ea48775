"""The worker's /readyz and /livez (its metrics port), which the operator-built pods probe: ready when
registered and ticking, live while the tick loop goes round. A Redis outage makes a real worker
process unready and never unlive (Kubernetes must not restart it and lose its open episodes); a hung
tick makes it unlive (the kubelet restarts it)."""

from __future__ import annotations

import signal
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from typing import Any

import pytest
import redis

from protocol.keys import PoolKeys
from protocol.local import free_port, worker_argv
from protocol.registry import Registry
from protocol.settings import Settings
from tests.conftest import RedisServer
from tests.integration.conftest import ROOT, make_platform, wait_for
from worker import health_server
from worker.engine import VectorEnv
from worker.health import HealthLimits
from worker.service import WorkerService
from worker.tasks import get_task


@pytest.fixture
def own_redis() -> Iterator[RedisServer]:
    """A private redis-server: the outage test stops and restarts it."""
    server = RedisServer()
    yield server
    server.stop()


def _get(url: str) -> tuple[int, str]:
    try:
        with urllib.request.urlopen(url, timeout=2) as resp:
            return int(resp.status), resp.read().decode()
    except urllib.error.HTTPError as exc:
        return int(exc.code), exc.read().decode()
    except OSError as exc:  # not listening yet
        return 0, str(exc)


def _code(url: str) -> int:
    return _get(url)[0]


def _probed_worker(plat: Any, name: str, **env: str) -> tuple[Any, str]:
    """A real 2-slot lift worker process of `plat` with its metrics (probe) port: (process, base URL)."""
    port = free_port()
    argv = worker_argv("lift", "local", 2, threads=1, metrics_port=port)
    return plat.processes.spawn(name, argv, {**plat.env, **env}, cwd=ROOT), f"http://127.0.0.1:{port}"


def test_a_worker_process_is_unready_but_live_through_a_redis_outage(own_redis: RedisServer) -> None:
    plat = make_platform(own_redis)
    try:
        proc, base = _probed_worker(plat, "worker probed", COBALT_READY_STALE_S="2")
        wait_for(lambda: _code(base + "/readyz") == 200, 60, "the worker ready")
        status, body = _get(base + "/readyz")
        assert "registered and ticking" in body
        assert _code(base + "/livez") == 200
        status, metrics = _get(base + "/metrics")  # the same port still serves Prometheus
        assert status == 200 and 'cobalt_worker_tick_seconds_count{region="local",task="lift"}' in metrics

        own_redis.stop()
        wait_for(lambda: _code(base + "/readyz") == 503, 30, "the worker unready without Redis")
        assert "no successful tick" in _get(base + "/readyz")[1]
        for _ in range(10):  # liveness never follows Redis: probed over several backoff rounds
            assert _code(base + "/livez") == 200
            time.sleep(0.3)
        assert proc.poll() is None

        own_redis.start()  # an empty Redis: the worker finds its lease gone and registers again
        wait_for(lambda: _code(base + "/readyz") == 200, 30, "the worker ready again")
        pool = PoolKeys("lift", "local")
        assert redis.Redis.from_url(plat.redis_url).hlen(pool.capacity) == 1
    finally:
        plat.stop()


def test_a_worker_started_before_redis_waits_live_and_registers_once_it_is_up(own_redis: RedisServer) -> None:
    """A worker pod may start before Redis (or during an outage): it waits, live and unready, and
    registers as soon as Redis answers, rather than exiting into a crash loop."""
    plat = make_platform(own_redis)
    own_redis.stop()
    try:
        proc, base = _probed_worker(plat, "worker early")
        wait_for(lambda: _code(base + "/livez") == 200, 60, "the worker live without Redis")
        for _ in range(10):  # several backoff rounds: still there, live, not ready
            assert proc.poll() is None
            assert _code(base + "/readyz") == 503 and _code(base + "/livez") == 200
            time.sleep(0.3)
        own_redis.start()
        wait_for(lambda: _code(base + "/readyz") == 200, 60, "the worker ready once Redis is up")
        assert redis.Redis.from_url(plat.redis_url).hlen(PoolKeys("lift", "local").capacity) == 1
    finally:
        plat.stop()


def test_a_draining_worker_stays_ready_until_it_exits(redis_server: RedisServer) -> None:
    """SIGTERM: the worker drains (serving its session) and says so while ready, then exits."""
    plat = make_platform(redis_server)
    try:
        proc, base = _probed_worker(plat, "worker drained")
        wait_for(lambda: _code(base + "/readyz") == 200, 60, "the worker ready")
        pool = PoolKeys("lift", "local")
        registry = Registry(redis.Redis.from_url(plat.redis_url))
        assert registry.claim(pool, "s1").status == "assigned"
        proc.send_signal(signal.SIGTERM)
        wait_for(lambda: "draining" in _get(base + "/readyz")[1], 30, "readiness saying draining")
        assert _code(base + "/readyz") == 200 and _code(base + "/livez") == 200
        registry.release(pool, "s1")
        wait_for(lambda: proc.poll() is not None, 30, "the drained worker to exit")
        assert proc.returncode == 0
    finally:
        plat.stop()


class _HangableEnv(VectorEnv):
    """The real engine, whose step can be made to block: stands in for a hung renderer or engine
    call (nothing real hangs on demand), with the rest of the worker real."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.hang = threading.Event()
        self.release = threading.Event()

    def step(self, *args: Any, **kwargs: Any) -> None:
        if self.hang.is_set():
            self.release.wait(60)
        super().step(*args, **kwargs)


def test_a_hung_tick_makes_the_worker_unlive_and_recovery_live_again(redis_url: str) -> None:
    task = get_task("lift")
    env = _HangableEnv(task, 1, threads=1)
    client = redis.Redis.from_url(redis_url)
    pool = PoolKeys("lift", "probes")
    service = WorkerService(Settings(redis_url=redis_url), task, pool, client, env)
    port = free_port()
    server = health_server.serve(
        port, service.health, HealthLimits(ready_stale_s=1.0, live_stale_s=1.5), "127.0.0.1"
    )
    base = f"http://127.0.0.1:{port}"
    loop = threading.Thread(target=service.run, daemon=True)
    try:
        assert _code(base + "/livez") == 503  # before the loop runs: the startup probe's phase
        loop.start()
        wait_for(lambda: _code(base + "/livez") == 200 and _code(base + "/readyz") == 200, 30, "ready, live")

        assert Registry(client).claim(pool, "s1").status == "assigned"  # a session: the engine steps
        env.hang.set()  # the next tick blocks inside the engine step
        wait_for(lambda: _code(base + "/livez") == 503, 30, "the hung worker unlive")
        assert "has not advanced" in _get(base + "/livez")[1]
        assert _code(base + "/readyz") == 503

        env.hang.clear()
        env.release.set()
        wait_for(lambda: _code(base + "/livez") == 200 and _code(base + "/readyz") == 200, 30, "live again")
    finally:
        env.hang.clear()
        env.release.set()
        service.stop_event.set()
        loop.join(30)
        server.shutdown()
    assert _code(base + "/livez") == 0  # the server is gone with it

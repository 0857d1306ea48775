"""A draining worker (SIGTERM, or the registry's draining flag) takes no new sessions, serves the ones
it has to the end, and exits when the last one leaves or its grace period runs out (real Redis, real
worker processes; DESIGN.md's worker contract)."""

from __future__ import annotations

import signal
import subprocess

import redis

from protocol.keys import PoolKeys
from protocol.registry import Registry
from tests.conftest import RedisServer
from tests.integration.conftest import make_platform, wait_for

POOL = PoolKeys("lift", "local")


def _worker_id(client: redis.Redis) -> str:
    [worker] = [w.decode() for w in client.hkeys(POOL.capacity)]
    return worker


def _states(client: redis.Redis, session: str) -> int:
    return int(client.xlen(POOL.state(session)))


def _exited(proc: subprocess.Popen[bytes]) -> bool:
    return proc.poll() is not None


def test_sigterm_drains_until_the_last_session_leaves(redis_server: RedisServer) -> None:
    plat = make_platform(redis_server)
    try:
        proc = plat.start_worker("w", 2)
        plat.wait_workers(1)
        client = redis.Redis.from_url(plat.redis_url)
        registry = Registry(client)
        worker = _worker_id(client)
        assert registry.claim(POOL, "s1").status == "assigned"
        wait_for(lambda: _states(client, "s1") > 0, 30, "the session's first state")

        proc.send_signal(signal.SIGTERM)
        wait_for(lambda: client.sismember(POOL.draining, worker), 30, "the worker marked draining")
        assert registry.claim(POOL, "s2").status == "queued"  # no new session lands on it
        seen = _states(client, "s1")
        wait_for(lambda: _states(client, "s1") > seen + 5, 30, "the held session still served")
        assert proc.poll() is None

        registry.release(POOL, "s1")  # the last session leaves: the worker exits on its own
        wait_for(lambda: _exited(proc), 30, "the drained worker to exit")
        assert proc.returncode == 0
        assert not client.hexists(POOL.capacity, worker)  # it left the registry
    finally:
        plat.stop()


def test_the_draining_flag_drains_and_the_grace_period_ends_it(redis_server: RedisServer) -> None:
    plat = make_platform(redis_server)
    try:
        proc = plat.start_worker("w", 2, extra_env={"COBALT_DRAIN_GRACE_S": "3"})
        plat.wait_workers(1)
        client = redis.Redis.from_url(plat.redis_url)
        registry = Registry(client)
        worker = _worker_id(client)
        assert registry.claim(POOL, "s1").status == "assigned"
        wait_for(lambda: _states(client, "s1") > 0, 30, "the session's first state")

        client.sadd(POOL.draining, worker)  # what the operator does before scaling down
        seen = _states(client, "s1")
        wait_for(lambda: _states(client, "s1") > seen + 5, 30, "the held session still served")
        # The session never leaves: the grace period ends the drain, and the worker exits cleanly.
        wait_for(lambda: _exited(proc), 60, "the worker to exit at the end of its grace period")
        assert proc.returncode == 0
        assert registry.claim(POOL, "s9").status == "queued"  # its slots are gone with it
    finally:
        plat.stop()

"""Redis, the gateway and two workers on separate test hosts (network namespaces, veth, a bridge).

Cutting one worker's link (not killing it) moves its sessions to the other worker; when the link
returns, the stale worker finds it was reaped, re-registers empty and never serves a moved session.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest
import redis

from protocol.keys import PoolKeys
from protocol.local import Child, Processes
from protocol.registry import Registry
from tests.integration import netns
from tests.integration.conftest import ROOT, Client, wait_for

WHY_NOT = netns.available()
pytestmark = pytest.mark.skipif(WHY_NOT is not None, reason=f"multi-host test: {WHY_NOT}")
POOL = PoolKeys("lift", "local")


@pytest.fixture
def hosts() -> Iterator[tuple[netns.Network, dict[str, object]]]:
    net = netns.Network(["redis", "gateway", "w1", "w2"])
    procs: dict[str, subprocess.Popen[bytes]] = {}
    try:
        net.up()
        redis_url = f"redis://{net.addresses['redis']}:6379/0"
        env = {
            **os.environ,
            "PYTHONPATH": ROOT,
            "COBALT_REDIS_URL": redis_url,
            "COBALT_RECORD": "0",
            "COBALT_HEARTBEAT_TTL_MS": "1500",
            "COBALT_HEARTBEAT_INTERVAL_S": "0.3",
            "COBALT_DISCONNECT_GRACE_S": "0.5",
        }
        exe = shutil.which("redis-server")
        assert exe is not None
        procs["redis"] = net.run(
            "redis",
            [
                exe,
                "--bind",
                net.addresses["redis"],
                "--port",
                "6379",
                "--save",
                "",
                "--appendonly",
                "no",
                "--protected-mode",
                "no",
            ],
            env,
            ROOT,
        )
        wait_for(lambda: _ping(redis_url), 20, "redis on its host")
        py = sys.executable
        for w in ("w1", "w2"):
            procs[w] = net.run(w, [py, "-m", "worker", "--slots", "2", "--threads", "1"], env, ROOT)
        wait_for(
            lambda: len(Registry(redis.Redis.from_url(redis_url)).status(POOL).workers) == 2,
            60,
            "two workers on their hosts",
        )
        procs["gateway"] = net.run(
            "gateway", [py, "-m", "gateway", "--host", "0.0.0.0", "--port", "8765", "--open"], env, ROOT
        )
        yield net, {"redis_url": redis_url, **procs}
    finally:
        try:
            # In the order that loses nothing (protocol.local.Processes): the gateway first (it releases
            # its sessions while Redis is up), then the workers with SIGINT (stop now; SIGTERM would make
            # a worker with a session drain, and wait out its grace once Redis is gone), then Redis.
            # What has not exited in 15 s is killed: never leave processes or namespaces behind.
            children = [Child(f"worker {n}" if n.startswith("w") else n, p) for n, p in procs.items()]
            Processes(children).stop(15)
        finally:
            net.down()


def _ping(url: str) -> bool:
    try:
        return bool(redis.Redis.from_url(url, socket_timeout=1).ping())
    except redis.RedisError:
        return False


async def connect(url: str) -> Client:
    deadline = time.monotonic() + 30
    while True:
        try:
            return await Client.connect(url)
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)


async def test_cut_link_moves_sessions_and_the_stale_worker_never_double_serves(
    hosts: tuple[netns.Network, dict[str, object]],
) -> None:
    net, env = hosts
    reg = Registry(redis.Redis.from_url(str(env["redis_url"])))
    c = await connect(f"ws://{net.addresses['gateway']}:8765/ws")
    await c.hello()
    first = await c.join()
    assert first["type"] == "assigned"
    victim_host = "w1" if first["worker"] == _worker_on(reg, env, "w1") else "w2"
    await c.pose([0.0, 0.0, 0.0])
    await c.state_after(c.seq)

    net.cut(victim_host)
    t0 = time.monotonic()
    released = await c.expect("released", timeout=15)
    moved = await c.expect("assigned", timeout=15)
    assert released["reason"] == "worker_lost" and moved["worker"] != first["worker"]
    await c.pose([0.0, 0.0, 0.01])
    assert (await c.state_after(c.seq))["worker"] == moved["worker"]
    print(f"re-homed after a link cut in {time.monotonic() - t0:.1f} s")

    net.restore(victim_host)  # the stale worker comes back: it must find it was reaped
    wait_for(lambda: len(reg.status(POOL).workers) == 2, 30, "the stale worker re-registered")
    c.states.clear()
    for k in range(40):
        await c.pose([0.0, 0.0, 0.01 + 0.0005 * k])
        await asyncio.sleep(0.05)
    await c.state_after(c.seq)
    assert {s["worker"] for s in c.states} == {moved["worker"]}, "a stale worker served the session"
    status = {w.worker: w.used for w in reg.status(POOL).workers}
    assert status[moved["worker"]] == 1 and sum(status.values()) == 1
    await c.close()


def _worker_on(reg: Registry, env: dict[str, object], host: str) -> str:
    """The worker id of the process on `host` (`ip netns exec` execs in place: same pid)."""
    client = redis.Redis.from_url(str(env["redis_url"]))
    pid = str(env[host].pid).encode()  # type: ignore[attr-defined]
    return next(
        w.worker for w in reg.status(POOL).workers if client.hget(POOL.worker(w.worker), "pid") == pid
    )

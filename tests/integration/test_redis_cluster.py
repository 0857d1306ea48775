"""The whole platform on a real 3-master Redis Cluster (three replicas) on loopback: gateway,
workers, the operator's Redis reads, `cobalt token revoke` and loadtest, with the pools on
different masters, and a master failover mid-run that loses no acknowledged step.

DESIGN.md promises the key layout runs unchanged on a cluster (every key a script touches shares
the pool's `{task:region}` hash tag and is passed in KEYS); this is that promise, run."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import h5py
import pytest

from cobalt_operator.handlers import _pods_of
from gateway.auth import create_token
from protocol.bus import connect, connect_async
from protocol.keys import PoolKeys
from protocol.local import free_port
from protocol.registry import AsyncRegistry, Registry
from tests.integration.conftest import ROOT, SECRET, Client, Platform, wait_for
from tests.redis_cluster import RedisCluster


@pytest.fixture(scope="module")
def rcluster() -> Iterator[RedisCluster]:
    c = RedisCluster(masters=3)
    yield c
    c.stop()


def spread(c: RedisCluster, n: int) -> list[PoolKeys]:
    """n lift pools whose hash tags live on n different masters."""
    by_master: dict[int, PoolKeys] = {}
    for i in range(200):
        pool = PoolKeys("lift", f"r{i}")
        by_master.setdefault(c.master_of(pool.base).port, pool)
        if len(by_master) == n:
            return list(by_master.values())
    raise AssertionError("could not spread the pools")


async def drive(c: Client, steps: int) -> dict:
    """Move the device 1 mm a step (an idle episode is no demo: dataset/keep.py)."""
    for i in range(steps):
        await c.pose([0.0, 0.0, 0.01 + 0.001 * (i % 40)])
        await asyncio.sleep(0.05)
    return await c.state_after(c.seq, timeout=20)


def _cluster_env(url: str, data_dir: Path, run: str) -> dict[str, str]:
    """The platform's environment on the cluster: short heartbeats and grace, so failovers show fast."""
    return {
        **os.environ,
        "COBALT_REDIS_URL": url,
        "COBALT_DATA_DIR": str(data_dir),
        "COBALT_RUN": run,
        "COBALT_SECRET": SECRET,
        "PYTHONPATH": ROOT,
        "COBALT_DISCONNECT_GRACE_S": "0.5",
        "COBALT_HEARTBEAT_TTL_MS": "3000",
        "COBALT_HEARTBEAT_INTERVAL_S": "0.3",
    }


def cli(env: dict[str, str], *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, *args], capture_output=True, text=True, cwd=ROOT, env=env, timeout=120
    )


async def test_the_platform_runs_on_a_redis_cluster_through_a_master_failover(
    rcluster: RedisCluster, tmp_path: Path
) -> None:
    pools = spread(rcluster, 2)
    masters = {rcluster.master_of(p.base).port for p in pools}
    assert len(masters) == 2
    env = _cluster_env(rcluster.url, tmp_path, "cluster")
    plat = Platform(rcluster.url, free_port(), env)
    try:
        for i, pool in enumerate(pools):
            plat.start_worker(f"w{i}", 2, region=pool.region, extra_env={"COBALT_POD_NAME": f"pod-{i}"})
            plat.wait_workers(1, region=pool.region)
        plat.start_gateway(open_mode=False)
        users = [f"u-{p.region}" for p in pools]
        clients = []
        for pool, user in zip(pools, users, strict=True):
            c = await Client.connect(plat.ws_url)
            await c.hello(create_token(SECRET, user, ["lift"], 3600, time.time()))
            assert (await c.join(region=pool.region))["type"] == "assigned"
            clients.append(c)
        acked = [(await drive(c, 10))["step"] for c in clients]

        # The operator's Redis reads, through the asyncio cluster client it uses.
        aclient = connect_async(rcluster.url)
        areg = AsyncRegistry(aclient)
        for i, pool in enumerate(pools):
            st = await areg.status(pool)
            assert (st.used, len(st.workers)) == (1, 1)
            assert await _pods_of(aclient, pool, st, set()) == {f"pod-{i}": (1, False)}
            assert await areg.drain_if_idle(pool, [st.workers[0].worker]) == ()  # busy: refused
        await aclient.aclose()

        # Failover of the master that holds pools[0], while both operators keep driving.
        driving = [asyncio.create_task(drive(c, 60)) for c in clients]
        await asyncio.sleep(0.7)
        old, new = await asyncio.to_thread(rcluster.failover, pools[0].base)
        assert rcluster.master_of(pools[0].base).port == new.port != old.port
        assert old.info("replication")["role"] == "slave"
        states = await asyncio.gather(*driving)
        for c, s in zip(clients, states, strict=True):
            assert s["seq"] == c.seq  # every command is applied and acknowledged after the failover
        acked = [s["step"] for s in states]
        assert all(a > 60 for a in acked)

        # `cobalt token revoke` on the cluster reaches the gateway: that session is closed.
        out = cli(env, "-m", "cobalt.cli", "token", "revoke", "--user", users[1], "--redis", rcluster.url)
        assert out.returncode == 0 and "revoked" in out.stdout, out.stderr
        err = await clients[1].expect("error", timeout=10)
        assert err["code"] == "auth_revoked"
        await clients[0].close()

        # Every acknowledged step is in the recorded episodes (the journal is written before a state).
        path = tmp_path / "lift-cluster.hdf5"

        def recorded() -> list[int]:
            try:
                with h5py.File(path, "r") as f:
                    return sorted(int(g.attrs["num_samples"]) for g in f["data"].values())
            except OSError:  # not there yet, or a worker holds its write lock
                return []

        wait_for(lambda: len(recorded()) == 2, 30, "both episodes saved")
        assert all(n >= a for n, a in zip(recorded(), sorted(acked), strict=True)), (recorded(), acked)
        reg = Registry(connect(rcluster.url))
        wait_for(lambda: all(reg.status(p).used == 0 for p in pools), 10, "both slots released")

        # loadtest, through an open gateway, with the pool status and frames read from the cluster.
        open_port = free_port()
        plat.start_gateway("gateway-open", port=open_port, open_mode=True)
        out_dir = tempfile.mkdtemp(prefix="cobalt-lt-")
        run = cli(
            env,
            "-m",
            "loadtest.cli",
            "run",
            "--clients",
            "2",
            "--url",
            f"ws://127.0.0.1:{open_port}/ws",
            "--redis",
            rcluster.url,
            "--region",
            pools[1].region,
            "--duration",
            "4",
            "--quiet",
            "--out",
            out_dir,
        )
        assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
        doc = json.loads((Path(out_dir) / "run.json").read_text())
        assert doc["clients"]["served"] == 2
    finally:
        plat.stop()


async def _drive_through(c: Client, steps: int) -> dict[str, int]:
    """Send `steps` poses 50 ms apart whatever happens, reading what comes back without blocking on
    it; then wait for a state acknowledging the last one. Counts re-homes (a second `assigned`) and
    typed errors: the connection itself must survive."""
    seen = {"rehomed": 0, "errors": 0}

    async def read() -> None:
        while True:
            msg = json.loads(await c.ws.recv())
            if msg["type"] == "state":
                c.states.append(msg)
            elif msg["type"] == "assigned":
                seen["rehomed"] += 1
            elif msg["type"] == "error":
                seen["errors"] += 1

    reader = asyncio.create_task(read())
    try:
        for i in range(steps):
            await c.pose([0.0, 0.0, 0.01 + 0.001 * (i % 40)])
            await asyncio.sleep(0.05)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (c.states and c.states[-1]["seq"] >= c.seq):
            await c.pose([0.0, 0.0, 0.02])  # keep the latest command fresh until it is applied
            await asyncio.sleep(0.1)
    finally:
        reader.cancel()
    assert c.states and c.states[-1]["seq"] >= c.seq, f"last command never acknowledged: {seen}"
    return {**seen, "step": int(c.states[-1]["step"])}


async def test_sessions_survive_a_master_killed_with_sigkill(tmp_path: Path) -> None:
    """A crash, not a handover: the master holding a pool is SIGKILLed mid-run (writes it had not
    replicated are lost), its replica is promoted after cluster-node-timeout. Both sessions, the one
    on the crashed master's pool and one on another master, keep going or are re-homed, and every
    command sent after the crash is applied and acknowledged."""
    rcluster = RedisCluster(masters=3)
    try:
        seed = rcluster.nodes[0].port
        pools = [p for p in spread(rcluster, 3) if rcluster.master_of(p.base).port != seed][:2]
        env = _cluster_env(rcluster.url, tmp_path, "crash")
        plat = Platform(rcluster.url, free_port(), env)
        try:
            for i, pool in enumerate(pools):
                plat.start_worker(f"w{i}", 2, region=pool.region)
                plat.wait_workers(1, region=pool.region)
            plat.start_gateway(open_mode=False)
            clients = []
            for pool in pools:
                c = await Client.connect(plat.ws_url)
                await c.hello(create_token(SECRET, f"u-{pool.region}", ["lift"], 3600, time.time()))
                assert (await c.join(region=pool.region))["type"] == "assigned"
                clients.append(c)
            before = [(await drive(c, 10))["step"] for c in clients]

            driving = [asyncio.create_task(_drive_through(c, 80)) for c in clients]
            await asyncio.sleep(0.7)
            dead, new = await asyncio.to_thread(rcluster.kill_master, pools[0].base)
            assert dead.proc.returncode == -9 and new.info("replication")["role"] == "master"
            results = await asyncio.gather(*driving)
            for r, b in zip(results, before, strict=True):
                # the session moved on after the crash, or was re-homed (a new episode: steps restart)
                assert r["step"] > b or r["rehomed"] > 0, r
            # ... and keeps being served: a worker whose heartbeat lapsed during the failover (a loaded
            # machine) re-homes its session a little later, so this too tolerates a re-home
            for c in clients:
                await _drive_through(c, 10)  # asserts the last command is acknowledged
            reg = Registry(connect(rcluster.url))
            wait_for(lambda: all(reg.status(p).used == 1 for p in pools), 20, "one live session per pool")
            print(f"\nkill -9 of the master of {pools[0].name}: {results}")
            for c in clients:
                await c.close()
        finally:
            plat.stop()
    finally:
        rcluster.stop()

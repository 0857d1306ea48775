"""Faults with real processes: a worker SIGKILLed with live sessions, Redis restarted, the gateway
SIGTERMed. Sessions move or resume, no slot leaks, no acknowledged step is lost."""

from __future__ import annotations

import asyncio
import signal
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import h5py
import pytest
import redis
import websockets

from dataset.robomimic import read_demo_infos
from loadtest import prom
from protocol.keys import PoolKeys
from protocol.local import GATEWAY_CLOSE_S, gateway_stop_s
from protocol.registry import Registry
from tests.conftest import RedisServer
from tests.integration.conftest import Client, Platform, close_all, make_platform, wait_for

POOL = PoolKeys("lift", "local")


@pytest.fixture
def own_redis() -> Iterator[RedisServer]:
    """A private redis-server: these tests restart it."""
    server = RedisServer()
    yield server
    server.stop()


def _http_status(url: str) -> int:
    try:
        with urllib.request.urlopen(url, timeout=2) as resp:
            return int(resp.status)
    except urllib.error.HTTPError as exc:
        return int(exc.code)


def status(plat: Platform) -> object:
    return Registry(redis.Redis.from_url(plat.redis_url)).status(POOL)


async def drive(c: Client, steps: int = 10) -> dict:
    for _ in range(steps):
        await c.pose([0.0, 0.0, 0.01])
        await asyncio.sleep(0.05)
    return await c.state_after(c.seq)


async def test_sigkill_a_worker_with_live_sessions_rehomes_them_within_5_s(
    redis_server: RedisServer, tmp_path: Path
) -> None:
    plat = make_platform(redis_server, COBALT_DATA_DIR=str(tmp_path), COBALT_RUN="faults")
    clients: list[Client] = []
    try:
        w1 = plat.start_worker("w1", 4)
        plat.wait_workers(1)
        plat.start_gateway()
        clients = [await Client.connect(plat.ws_url) for _ in range(3)]
        for c in clients:
            await c.hello()
            assert (await c.join())["type"] == "assigned"
        joined = time.monotonic()
        plat.start_worker("w2", 4)
        plat.wait_workers(2)
        acked = [(await drive(c))["step"] for c in clients]
        await asyncio.sleep(max(0.0, 6.0 - (time.monotonic() - joined)))  # sessions older than a re-home
        w1.send_signal(signal.SIGKILL)
        t0 = time.monotonic()
        moved = await asyncio.gather(*(c.expect("assigned", timeout=10) for c in clients))
        rehomed = time.monotonic() - t0
        for c in clients:
            await drive(c, 2)
        elapsed = time.monotonic() - t0
        assert elapsed < 5.0, f"re-homed in {elapsed:.1f} s"
        # The assignment histogram counts a re-home's wait from the loss, not the session's age (6 s
        # and more): what the queue-wait alert reads must not fire after a worker loss.
        with urllib.request.urlopen(f"http://127.0.0.1:{plat.port}/metrics", timeout=5) as resp:
            scrape = prom.parse(resp.read().decode())
        waits = "cobalt_gateway_assignment_seconds"
        assert scrape.buckets[waits][-1][1] == 6  # 3 joins, 3 re-homes
        assert scrape.sums[waits] < 3 * rehomed + 1.0, (scrape.sums[waits], rehomed)
        assert len({m["worker"] for m in moved}) == 1
        st = status(plat)
        assert (st.used, len(st.workers)) == (3, 1)  # nothing leaked, the dead worker is gone
        # The killed worker's episodes are finalized by the survivor, every acknowledged step kept.
        path = tmp_path / "lift-faults.hdf5"
        wait_for(
            lambda: (
                path.exists() and sum(d.attrs.get("interrupted", False) for d in read_demo_infos(path)) == 3
            ),
            30,
            "the dead worker's journals swept into the dataset by the survivor",
        )
    finally:
        await close_all(clients)
        plat.stop()
    with h5py.File(tmp_path / "lift-faults.hdf5", "r") as f:
        crashed = sorted(int(g.attrs["num_samples"]) for g in f["data"].values() if g.attrs["interrupted"])
    assert len(crashed) == 3
    assert all(n >= a for n, a in zip(crashed, sorted(acked), strict=True))


async def test_redis_restart_everything_recovers_within_10_s(own_redis: RedisServer) -> None:
    plat = make_platform(own_redis)
    opened: list[Client] = []
    try:
        plat.start_basic(2)
        c = await Client.joined(plat.ws_url)
        opened.append(c)
        await drive(c, 3)
        own_redis.stop()
        await asyncio.sleep(1.0)
        await c.pose([0.0, 0.0, 0.0])  # the connection stays up while Redis is gone
        # Readiness reports the outage; liveness does not (Kubernetes must not restart the gateway).
        unready = lambda: _http_status(plat.http_url + "/healthz") == 503  # noqa: E731
        await asyncio.to_thread(wait_for, unready, 10, "the gateway unready")
        assert await asyncio.to_thread(_http_status, plat.http_url + "/livez") == 200
        own_redis.start()
        t0 = time.monotonic()
        await c.expect("assigned", timeout=10)
        state = await drive(c, 3)
        assert time.monotonic() - t0 < 10.0
        assert state["seq"] == c.seq
        wait_for(lambda: status(plat).used == 1, 5, "registry consistent after the restart")
        with urllib.request.urlopen(plat.http_url + "/healthz") as resp:
            assert resp.status == 200
    finally:
        await close_all(opened)
        plat.stop()


async def test_sigterm_gateway_releases_every_session_though_its_clients_never_answer(
    redis_server: RedisServer,
) -> None:
    """Two clients that stopped reading (frozen browser tabs) never answer the gateway's close: each
    close waits out its own timeout, both at once, so the gateway exits by itself well within what
    `cobalt up` waits for it (gateway_stop_s) and both slots are released, not left claimed."""
    plat = make_platform(redis_server, COBALT_SHUTDOWN_GRACE_S="1")
    frozen: list[Client] = []
    try:
        plat.start_basic(2)
        frozen = [await Client.joined(plat.ws_url) for _ in range(2)]
        wait_for(lambda: status(plat).used == 2, 10, "both assigned")
        for c in frozen:
            c.ws.transport.pause_reading()
        t0 = time.monotonic()
        plat.procs["gateway"].send_signal(signal.SIGTERM)
        assert plat.procs["gateway"].wait(gateway_stop_s({"COBALT_SHUTDOWN_GRACE_S": "1"})) == 0
        assert time.monotonic() - t0 < 1 + GATEWAY_CLOSE_S + 3  # one close timeout, not one per client
        wait_for(lambda: status(plat).used == 0, 5, "both slots released")
    finally:
        for c in frozen:
            c.ws.transport.abort()
        plat.stop()


async def test_sigterm_gateway_tells_clients_who_reconnect_to_the_next_one(redis_server: RedisServer) -> None:
    plat = make_platform(redis_server, COBALT_SHUTDOWN_GRACE_S="1")
    try:
        plat.start_basic(2)
        c = await Client.joined(plat.ws_url)
        plat.procs["gateway"].send_signal(signal.SIGTERM)
        notice = await c.expect("shutdown", timeout=5)
        assert notice["reconnect"] is True
        with pytest.raises(websockets.ConnectionClosed) as info:
            while True:
                await asyncio.wait_for(c.ws.recv(), 10)
        assert info.value.rcvd is not None and info.value.rcvd.code == 1001
        assert plat.procs["gateway"].wait(15) == 0
        wait_for(lambda: status(plat).used == 0, 5, "the old session's slot released")
        plat.start_gateway("gateway2")  # the replacement (same port)
        again = await Client.connect(plat.ws_url)
        await again.hello()
        assert (await again.join())["type"] == "assigned"
        assert (await drive(again, 2))["seq"] == again.seq
        assert status(plat).used == 1
        await again.close()
    finally:
        plat.stop()

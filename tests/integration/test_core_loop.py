"""Client -> gateway -> Redis -> worker -> state back, with real processes and a real Redis."""

from __future__ import annotations

import asyncio
import json
import math
import signal

import numpy as np
import redis

from protocol.keys import PoolKeys
from protocol.registry import Registry
from tests.conftest import RedisServer
from tests.integration.conftest import Client, Platform, close_all, make_platform, wait_for

POOL = PoolKeys("lift", "local")


def used_slots(plat: Platform) -> int:
    return Registry(redis.Redis.from_url(plat.redis_url)).status(POOL).used


async def test_join_is_assigned_with_task_info_and_state_flows(platform16: Platform) -> None:
    c = await Client.connect(platform16.ws_url)
    welcome = await c.hello()
    assert "lift" in welcome["tasks"]
    assigned = await c.join()
    assert assigned["type"] == "assigned"
    assert assigned["task_info"]["rate_hz"] == 20
    assert 0 <= assigned["slot"] < 16
    await c.pose([0, 0, 0])
    state = await c.state_after(1)
    assert state["session"] == assigned["session"]
    assert len(state["ee"]["p"]) == 3 and state["t_applied"] >= state["t_recv"] >= state["t_sent"] > 0
    await c.send({"type": "leave"})
    await c.expect("left")
    await c.close()
    wait_for(lambda: used_slots(platform16) == 0, 5, "slot released")


async def drive(c: Client, offset: np.ndarray, seconds: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    first = await c.expect("state")
    start = np.array(first["ee"]["p"])
    steps = int(seconds * 20)
    for k in range(steps + 1):
        await c.pose(list(offset * min(1.0, k / (steps * 0.6))))
        await asyncio.sleep(0.05)
    final = await c.state_after(c.seq)
    await asyncio.sleep(0.3)
    final = await c.state_after(c.seq)
    return start, np.array(final["ee"]["p"])


async def test_16_clients_each_move_their_own_end_effector(platform16: Platform) -> None:
    clients = [await Client.connect(platform16.ws_url) for _ in range(16)]
    for c in clients:
        await c.hello()
        assert (await c.join())["type"] == "assigned"
    # Distinct device motions: 8 cm around a circle, alternating 4 cm up and down.
    offsets = [
        np.array(
            [0.08 * math.cos(i * math.pi / 8), 0.08 * math.sin(i * math.pi / 8), 0.04 if i % 2 else -0.04]
        )
        for i in range(16)
    ]
    results = await asyncio.gather(*(drive(c, o) for c, o in zip(clients, offsets, strict=True)))
    for i, (start, end) in enumerate(results):
        moved = end - start
        errors = [np.linalg.norm(moved - o) for o in offsets]
        assert errors[i] < 0.02, f"client {i} moved {moved}, wanted {offsets[i]}"
        assert int(np.argmin(errors)) == i
    assert used_slots(platform16) == 16
    for c in clients:
        await c.close()  # disconnect without leave: released after the grace period
    wait_for(lambda: used_slots(platform16) == 0, 10, "all slots released after disconnect grace")


async def test_64_concurrent_joins_for_16_slots_never_assign_a_slot_twice(platform16: Platform) -> None:
    clients = [await Client.connect(platform16.ws_url) for _ in range(64)]
    await asyncio.gather(*(c.hello() for c in clients))
    replies = await asyncio.gather(*(c.join() for c in clients))
    assigned = [(r["worker"], r["slot"]) for r in replies if r["type"] == "assigned"]
    queued = sorted(r["position"] for r in replies if r["type"] == "queued")
    assert len(assigned) == 16 and len(set(assigned)) == 16
    assert queued == list(range(1, 49))
    for c in clients:
        await c.close()
    wait_for(lambda: used_slots(platform16) == 0, 10, "slots released")


async def test_full_task_queues_then_assigns_when_a_slot_frees(redis_server: RedisServer) -> None:
    plat = make_platform(redis_server)
    opened: list[Client] = []
    try:
        plat.start_basic(2)
        a, b, c = opened = [await Client.connect(plat.ws_url) for _ in range(3)]
        for x in (a, b, c):
            await x.hello()
        assert (await a.join())["type"] == "assigned"
        assert (await b.join())["type"] == "assigned"
        queued = await c.join()
        assert (queued["type"], queued.get("position")) == ("queued", 1), queued
        await c.pose([0, 0, 0])
        assert (await c.expect("error"))["code"] == "not_assigned"
        await a.send({"type": "leave"})
        assigned = await c.expect("assigned", timeout=5)
        assert assigned["slot"] in (0, 1)
        await c.pose([0, 0, 0])
        assert (await c.state_after(1))["session"] == assigned["session"]
    finally:
        await close_all(opened)
        plat.stop()


async def test_worker_that_stops_heartbeating_loses_its_slots_and_sessions_rehome(
    redis_server: RedisServer,
) -> None:
    plat = make_platform(redis_server)
    opened: list[Client] = []
    try:
        w1 = plat.start_worker("w1", 2)
        plat.wait_workers(1)
        plat.start_gateway()
        c = await Client.connect(plat.ws_url)
        opened.append(c)
        await c.hello()
        first = await c.join()
        w2 = plat.start_worker("w2", 2)
        plat.wait_workers(2)
        victim = w1 if first["worker"].endswith(str(w1.pid)) or str(w1.pid) in first["worker"] else w2
        victim.send_signal(signal.SIGSTOP)  # frozen: no heartbeat, no ticks
        released = await c.expect("released", timeout=10)
        assert released["reason"] == "worker_lost"
        again = await c.expect("assigned", timeout=10)
        assert again["worker"] != first["worker"]
        await c.pose([0, 0, 0])
        assert (await c.state_after(1))["session"] == again["session"]
        status = Registry(redis.Redis.from_url(plat.redis_url)).status(POOL)
        assert [w.worker for w in status.workers] == [again["worker"]]
        assert status.used == 1
        victim.send_signal(signal.SIGCONT)  # back from the dead: re-registers empty, never double-serves
        plat.wait_workers(2)
        status = Registry(redis.Redis.from_url(plat.redis_url)).status(POOL)
        assert {w.worker: w.used for w in status.workers}[again["worker"]] == 1
        assert status.used == 1
    finally:
        await close_all(opened)
        plat.stop()


async def test_healthz_and_metrics(platform16: Platform) -> None:
    import urllib.request

    with urllib.request.urlopen(platform16.http_url + "/healthz") as resp:
        health = json.loads(resp.read())
    assert health["status"] == "ok" and "lift" in health["tasks"]
    with urllib.request.urlopen(platform16.http_url + "/metrics") as resp:
        text = resp.read().decode()
    assert "cobalt_gateway_connections" in text


async def test_a_command_burst_is_coalesced_and_every_client_gets_its_latest(platform16: Platform) -> None:
    """Commands reach Redis in coalesced MSETs (gateway/bus.py): a burst of 80 commands from 8 clients
    takes fewer writes than commands, and each client's newest command is the one applied."""
    r = redis.Redis.from_url(platform16.redis_url)
    clients = [await Client.connect(platform16.ws_url) for _ in range(8)]
    for c in clients:
        await c.hello()
        assert (await c.join())["type"] == "assigned"
    before = r.info("commandstats").get("cmdstat_mset", {}).get("calls", 0)
    for k in range(10):
        for c in clients:
            await c.pose([0.0, 0.0, 0.002 * k])
    states = [await c.state_after(c.seq) for c in clients]
    msets = r.info("commandstats").get("cmdstat_mset", {}).get("calls", 0) - before
    assert all(s["seq"] == c.seq == 10 for s, c in zip(states, clients, strict=True))
    assert 1 <= msets < 80, f"{msets} MSETs for 80 commands"
    for c in clients:
        await c.close()
    wait_for(lambda: used_slots(platform16) == 0, 10, "slots released")

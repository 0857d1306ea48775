"""Security through the real gateway: revocation, per-user limits, isolation, origins, slow clients."""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator

import numpy as np
import pytest
import websockets

from gateway.auth import create_token
from tests.conftest import RedisServer
from tests.integration.conftest import ROOT, SECRET, Client, Platform, make_platform, wait_for


@pytest.fixture(scope="module")
def plat(redis_server: RedisServer) -> Iterator[tuple[Platform, str]]:
    """A token-checking gateway (2 sessions per user) and an 8-slot worker."""
    p = make_platform(redis_server, COBALT_MAX_SESSIONS_PER_USER="2")
    p.start_worker("w", 8)
    p.wait_workers(1)
    p.start_gateway(open_mode=False)
    yield p, f"ws://127.0.0.1:{p.port}/ws"
    p.stop()


def token(user: str, ttl: float = 3600) -> str:
    return create_token(SECRET, user, ["lift"], ttl, time.time())


def cobalt(plat: Platform, *args: str) -> str:
    out = subprocess.run([sys.executable, "-m", "cobalt.cli", *args], capture_output=True, text=True,
                         cwd=ROOT, env=plat.env, timeout=60, check=True)
    return out.stdout


async def expect_closed(c: Client, code: int) -> None:
    with pytest.raises(websockets.ConnectionClosed) as info:
        while True:
            await asyncio.wait_for(c.ws.recv(), 10)
    assert info.value.rcvd is not None and info.value.rcvd.code == code


async def test_revoked_token_is_refused_and_its_live_session_closed(plat: tuple[Platform, str]) -> None:
    p, url = plat
    t = token("mallory")
    live = await Client.connect(url)
    await live.hello(t)
    assert (await live.join())["type"] == "assigned"
    assert "revoked" in cobalt(p, "token", "revoke", "--token", t)
    err = await live.expect("error", timeout=10)
    assert (err["code"], err["fatal"]) == ("auth_revoked", True)
    await expect_closed(live, 4001)
    again = await Client.connect(url)
    await again.send({"type": "hello", "token": t})
    assert (await again.expect("error"))["code"] == "auth_revoked"
    # Revoking a user revokes the tokens they hold, not the ones issued afterwards.
    old = token("trudy")
    cobalt(p, "token", "revoke", "--user", "trudy")
    time.sleep(1.1)
    newer = token("trudy")
    await asyncio.sleep(3)  # gateways refresh revocations every 2 s
    c = await Client.connect(url)
    await c.send({"type": "hello", "token": old})
    assert (await c.expect("error"))["code"] == "auth_revoked"
    d = await Client.connect(url)
    assert (await d.hello(newer))["user"] == "trudy"
    await d.close()


async def test_per_user_session_limit(plat: tuple[Platform, str]) -> None:
    _, url = plat
    t = token("ada")
    clients = [await Client.connect(url) for _ in range(3)]
    for c in clients:
        await c.hello(t)
    assert (await clients[0].join())["type"] == "assigned"
    assert (await clients[1].join())["type"] == "assigned"
    refused = await clients[2].join()
    assert (refused["type"], refused["code"]) == ("error", "too_many_sessions")
    await clients[0].send({"type": "leave"})
    await clients[0].expect("left")
    assert (await clients[2].join())["type"] == "assigned"  # the same connection, still usable
    for c in clients:
        await c.close()


async def test_commands_naming_another_session_only_move_the_senders_own_arm(
    plat: tuple[Platform, str],
) -> None:
    _, url = plat
    a, b = await Client.connect(url), await Client.connect(url)
    await a.hello(token("alice"))
    await b.hello(token("bob"))
    victim = await a.join()
    await b.join()
    start_a = np.array((await a.expect("state"))["ee"]["p"])
    start_b = np.array((await b.expect("state"))["ee"]["p"])
    for k in range(30):
        b.seq += 1
        await b.send({"type": "cmd", "session": victim["session"], "worker": victim["worker"],
                      "slot": victim["slot"], "seq": b.seq, "t": time.time() * 1000, "mode": "pose",
                      "pose": {"p": [0.0, 0.0, 0.004 * k], "q": [1, 0, 0, 0]}, "engaged": True})
        await asyncio.sleep(0.05)
    moved_b = np.array((await b.state_after(b.seq))["ee"]["p"]) - start_b
    moved_a = np.array((await a.expect("state"))["ee"]["p"]) - start_a
    assert moved_b[2] > 0.08
    assert np.linalg.norm(moved_a) < 0.005
    assert all(s["session"] == victim["session"] for s in a.states)  # and A sees only its own state
    await a.close()
    await b.close()


async def test_rate_limit_warns_once_and_the_session_keeps_working(plat: tuple[Platform, str]) -> None:
    _, url = plat
    c = await Client.connect(url)
    await c.hello(token("flooder"))
    await c.join()
    for _ in range(200):  # 200 commands at once: way over 40/s
        await c.pose([0.0, 0.0, 0.0])
    err = await c.expect("error")
    assert err["code"] == "rate_limited" and not err["fatal"]
    await asyncio.sleep(1.0)
    await c.pose([0.0, 0.0, 0.01])
    assert (await c.state_after(c.seq))["seq"] == c.seq
    errors = [m for m in c.states if m.get("type") == "error"]
    assert errors == []
    await c.close()


async def test_foreign_origins_are_refused(plat: tuple[Platform, str]) -> None:
    p, url = plat
    with pytest.raises(websockets.InvalidStatus) as info:
        await websockets.connect(url, origin="http://evil.example")
    assert info.value.response.status_code == 403
    same = await websockets.connect(url, origin=f"http://127.0.0.1:{p.port}")
    await same.close()


async def test_a_client_that_never_reads_gets_states_dropped_not_buffered(
    plat: tuple[Platform, str],
) -> None:
    p, url = plat
    slow = await websockets.connect(url, max_queue=1)
    await slow.send(json.dumps({"type": "hello", "token": token("sloth")}))
    await slow.send(json.dumps({"type": "join", "task": "lift"}))
    raw = slow.transport.get_extra_info("socket")
    raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    slow.transport.pause_reading()  # stop reading: the gateway's writes back up

    def dropped() -> float:
        with urllib.request.urlopen(p.http_url + "/metrics") as resp:
            for line in resp.read().decode().splitlines():
                if line.startswith("cobalt_gateway_dropped_messages_total"):
                    return float(line.split()[-1])
        return 0.0

    before = dropped()
    fast = await Client.connect(url)
    await fast.hello(token("hare"))
    await fast.join()
    for _ in range(40):  # meanwhile another client is served normally
        await fast.pose([0.0, 0.0, 0.0])
        await asyncio.sleep(0.05)
    assert (await fast.state_after(fast.seq))["seq"] == fast.seq
    wait_for(lambda: dropped() > before + 10, 20, "states dropped for the slow client")
    await fast.close()
    slow.transport.abort()


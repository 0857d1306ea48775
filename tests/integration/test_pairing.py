"""Pairing through the real gateway, Redis and a lift worker: security of the codes, and a paired
device taking over an arm while the first one keeps (or gives up) the session.

Lift has one arm ("main"), so pairing here hands that arm to the second device (a phone driving
while a laptop shows the video); the two-arm end-to-end test is tests/integration/test_bimanual.py.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import redis

from gateway.auth import create_token
from protocol.keys import PoolKeys, pair_code
from tests.conftest import RedisServer
from tests.integration.conftest import SECRET, Client, Platform, demo_of, make_platform, wait_for

TTL_S = 4.0
POOL = PoolKeys("lift", "local")


@pytest.fixture(scope="module")
def plat(redis_server: RedisServer) -> Iterator[tuple[Platform, str]]:
    """A token-checking gateway whose pairing codes live TTL_S seconds, and an 8-slot lift worker."""
    p = make_platform(redis_server, COBALT_PAIR_CODE_TTL_S=str(TTL_S), COBALT_MAX_SESSIONS_PER_USER="4")
    p.start_worker("w", 8)
    p.wait_workers(1)
    p.start_gateway(open_mode=False)
    yield p, f"ws://127.0.0.1:{p.port}/ws"
    p.stop()


def token(user: str) -> str:
    return create_token(SECRET, user, ["lift"], 3600, time.time())


async def first_device(url: str, user: str) -> tuple[Client, str]:
    c = await Client.connect(url)
    await c.hello(token(user))
    assigned = await c.join(device="keyboard")
    assert assigned["type"] == "assigned", assigned
    return c, assigned["session"]


async def code_for(c: Client, arm: str = "main") -> dict[str, Any]:
    await c.send({"type": "pair_request", "arm": arm})
    return await c.expect("pair_code")


async def second_device(url: str, user: str) -> Client:
    c = await Client.connect(url)
    await c.hello(token(user))
    return c


async def pair(c: Client, code: str, session: str | None = None) -> dict[str, Any]:
    body: dict[str, Any] = {"type": "pair_join", "code": code, "device": "phone"}
    if session:
        body["session"] = session
    await c.send(body)
    return await c.next_of(("paired", "error"))


async def alive(c: Client) -> None:
    await c.send({"type": "ping", "t": 1})
    assert (await c.next_of(("pong",)))["type"] == "pong"


async def test_a_code_is_single_use(plat: tuple[Platform, str]) -> None:
    _, url = plat
    a, sid = await first_device(url, "ada")
    code = await code_for(a)
    assert (
        code["session"] == sid and code["arm"] == "main" and code["url"].startswith(f"/?pair={code['code']}")
    )
    assert code["expires_s"] == TTL_S
    b = await second_device(url, "ada")
    ok = await pair(b, code["code"].lower(), sid)  # typed by hand: case does not matter
    assert ok["type"] == "paired" and ok["session"] == sid and ok["arm"] == "main"
    assert ok["task_info"]["arms"] == ["main"]
    c = await second_device(url, "ada")
    again = await pair(c, code["code"])
    assert (again["type"], again["code"], again["fatal"]) == ("error", "pair_invalid", False)
    await alive(c)
    for x in (a, b, c):
        await x.close()


async def test_a_code_expires(plat: tuple[Platform, str]) -> None:
    _, url = plat
    a, _ = await first_device(url, "bea")
    code = await code_for(a)
    await asyncio.sleep(TTL_S + 0.5)
    b = await second_device(url, "bea")
    late = await pair(b, code["code"])
    assert (late["type"], late["code"]) == ("error", "pair_invalid")
    assert not redis.Redis.from_url(plat[0].redis_url).exists(pair_code(code["code"]))
    await alive(b)
    await a.close()
    await b.close()


async def test_another_user_cannot_use_a_code_nor_burn_it(plat: tuple[Platform, str]) -> None:
    _, url = plat
    a, sid = await first_device(url, "cyd")
    code = await code_for(a)
    mallory = await second_device(url, "mallory")
    stolen = await pair(mallory, code["code"], sid)
    assert (stolen["type"], stolen["code"], stolen["fatal"]) == ("error", "pair_forbidden", False)
    await alive(mallory)
    mallory_cmd = {
        "type": "cmd",
        "seq": 1,
        "t": time.time() * 1000,
        "mode": "twist",
        "twist": {"v": [0, 0, 0.1], "w": [0, 0, 0]},
    }
    await mallory.send(mallory_cmd)
    assert (await mallory.next_of(("error",)))["code"] == "not_joined"  # she drives nothing
    owner = await second_device(url, "cyd")
    assert (await pair(owner, code["code"], sid))["type"] == "paired"  # the code survived her attempt
    for x in (a, mallory, owner):
        await x.close()


async def test_a_code_cannot_join_another_session(plat: tuple[Platform, str]) -> None:
    _, url = plat
    a, sid_a = await first_device(url, "dov")
    b, sid_b = await first_device(url, "dov")  # the same user's other session
    code = await code_for(a)
    c = await second_device(url, "dov")
    wrong = await pair(c, code["code"], sid_b)
    assert (wrong["type"], wrong["code"]) == ("error", "pair_forbidden")
    right = await pair(c, code["code"], sid_a)
    assert right["type"] == "paired" and right["session"] == sid_a != sid_b
    for x in (a, b, c):
        await x.close()


async def test_bad_codes_get_typed_non_fatal_errors(plat: tuple[Platform, str]) -> None:
    _, url = plat
    c = await second_device(url, "eve")
    unknown = await pair(c, "ZZZZZZZZ")
    assert (unknown["code"], unknown["fatal"]) == ("pair_invalid", False)
    await c.send({"type": "pair_join", "code": "../../etc"})
    assert (await c.next_of(("error",)))["code"] == "invalid_message"
    await c.send({"type": "pair_request", "arm": "main"})
    assert (await c.next_of(("error",)))["code"] == "not_joined"
    await alive(c)
    await c.close()


async def test_paired_device_takes_the_arm_and_the_session_outlives_the_first_device(
    plat: tuple[Platform, str],
) -> None:
    p, url = plat
    r = redis.Redis.from_url(p.redis_url)
    a, sid = await first_device(url, "fay")
    code = await code_for(a)
    b = await second_device(url, "fay")
    assert (await pair(b, code["code"], sid))["type"] == "paired"
    arms = await a.next_of(("arms",))
    assert (arms["mine"], arms["paired"]) == ([], ["main"])  # the first device handed its arm over
    await a.pose([0, 0, 0])
    assert (await a.next_of(("error",)))["code"] == "not_your_arm"
    start = (await b.state_after(-1))["ee"]["p"]
    for i in range(12):  # the paired device drives: the arm moves up
        await b.pose([0, 0, 0.004 * i])
        await asyncio.sleep(0.05)
    moved = await b.state_after(b.seq)
    assert moved["ee"]["p"][2] > start[2] + 0.02
    # The first device leaves: the session (and its slot) stays for the paired one, which keeps driving.
    await a.send({"type": "leave"})
    await a.next_of(("left",))
    await asyncio.sleep(0.5)
    assert r.hexists(POOL.sessions, sid)
    for i in range(12, 24):
        await b.pose([0, 0, 0.004 * i])
        await asyncio.sleep(0.05)
    later = await b.state_after(b.seq)
    assert later["ee"]["p"][2] > moved["ee"]["p"][2] + 0.02
    # The last device out gives the slot back.
    await b.send({"type": "leave"})
    await b.next_of(("left",))
    wait_for(lambda: not r.hexists(POOL.sessions, sid), 10, "the shared slot released")
    assert not r.exists(POOL.members(sid))
    # The demo records who drove: the pairing and the unpairing of the arm, between its steps.
    data_dir = Path(p.env["COBALT_DATA_DIR"])
    events = await asyncio.to_thread(demo_of, data_dir, "lift", sid, lambda d: json.loads(d.attrs["events"]))
    assert [(e["op"], e["arm"]) for e in events] == [("pair", "main"), ("unpair", "main")]
    assert events[0]["user"] == "fay" and events[0]["device"] == "phone"
    assert 0 <= events[0]["step"] < events[1]["step"]
    await a.close()
    await b.close()


async def test_a_dropped_paired_device_gives_its_arm_back(plat: tuple[Platform, str]) -> None:
    p, url = plat
    a, sid = await first_device(url, "gus")
    code = await code_for(a)
    b = await second_device(url, "gus")
    assert (await pair(b, code["code"], sid))["type"] == "paired"
    assert (await a.next_of(("arms",)))["mine"] == []
    await b.ws.close()  # dropped: released after the disconnect grace (0.5 s here)
    back = await a.next_of(("arms",), timeout=15)
    assert (back["mine"], back["paired"]) == (["main"], [])
    start = (await a.state_after(-1))["ee"]["p"]
    for i in range(12):
        await a.pose([0, 0, 0.004 * i])
        await asyncio.sleep(0.05)
    assert (await a.state_after(a.seq))["ee"]["p"][2] > start[2] + 0.02  # the first device drives again
    assert redis.Redis.from_url(p.redis_url).hexists(POOL.sessions, sid)
    await a.close()

"""Two paired clients drive the two arms of one two_arm_lift session through the real gateway, Redis
and worker (processes): each moves only its own arm; the paired one leaving mid-episode leaves the
other arm driving, and the stored demo is consistent (every step has both arms' actions, the events
say when the left arm was paired and unpaired, the left arm holds still once unpaired).
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gateway.auth import create_token
from tests.conftest import RedisServer
from tests.integration.conftest import SECRET, Client, Platform, demo_of, make_platform

TASK = "two_arm_lift"


@pytest.fixture(scope="module")
def plat(redis_server: RedisServer) -> Iterator[tuple[Platform, str]]:
    from worker.tasks import discover

    if TASK not in discover():
        pytest.skip(f"no {TASK} task: bimanual-sim's two-arm tasks are not merged")
    p = make_platform(redis_server, COBALT_MAX_SESSIONS_PER_USER="4")
    p.start_worker("w", 2, task=TASK)
    p.wait_workers(1, task=TASK)
    p.start_gateway(open_mode=False)
    yield p, f"ws://127.0.0.1:{p.port}/ws"
    p.stop()


def token(user: str) -> str:
    return create_token(SECRET, user, [TASK], 3600, time.time())


async def latest(c: Client, settle_s: float = 0.5) -> dict[str, Any]:
    """The newest state once the arms have come to rest (a twist's motion ends a few ticks late)."""
    await asyncio.sleep(settle_s)
    msg = await c.next_of(("state",))
    for _ in range(1000):  # queued states come at once; waiting for a live one (every 50 ms) times out
        try:
            msg = await c.next_of(("state",), timeout=0.03)
        except TimeoutError:
            break
    return msg


async def twist(c: Client, v: list[float], arm: str | None = None) -> None:
    c.seq += 1
    body: dict[str, Any] = {
        "type": "cmd",
        "seq": c.seq,
        "t": time.time() * 1000,
        "mode": "twist",
        "twist": {"v": v, "w": [0, 0, 0]},
    }
    if arm:
        body["arm"] = arm
    await c.send(body)


async def drive(c: Client, v: list[float], seconds: float, arm: str | None = None) -> None:
    for _ in range(int(seconds * 20)):
        await twist(c, v, arm)
        await asyncio.sleep(0.05)


def p(state: dict[str, Any], arm: str) -> np.ndarray:
    return np.array(state["arms"][arm]["ee"]["p"])


async def paired_pair(url: str, user: str) -> tuple[Client, Client, str]:
    a = await Client.connect(url)
    await a.hello(token(user))
    assigned = await a.join(task=TASK, device="keyboard")
    assert assigned["type"] == "assigned" and assigned["task_info"]["arms"] == ["right", "left"]
    sid = assigned["session"]
    await a.send({"type": "pair_request", "arm": "left"})
    code = await a.next_of(("pair_code",))
    b = await Client.connect(url)
    await b.hello(token(user))
    await b.send({"type": "pair_join", "code": code["code"], "session": sid, "device": "phone"})
    ok = await b.next_of(("paired", "error"))
    assert ok["type"] == "paired" and ok["arm"] == "left", ok
    arms = await a.next_of(("arms",))
    assert (arms["mine"], arms["paired"]) == (["right"], ["left"])
    return a, b, sid


async def test_two_paired_clients_each_move_only_their_own_arm(plat: tuple[Platform, str]) -> None:
    _, url = plat
    a, b, _ = await paired_pair(url, "ada")
    s0 = await latest(a)
    await drive(a, [0, 0, 0.05], 1.5)  # the first device: its arm (right) up, no arm named
    s1 = await latest(a)
    assert p(s1, "right")[2] - p(s0, "right")[2] > 0.03
    assert np.abs(p(s1, "left") - p(s0, "left")).max() < 0.005
    await drive(b, [0.05, 0, 0], 1.5)  # the paired device: its arm (left) forward
    s2 = await latest(b)
    assert p(s2, "left")[0] - p(s1, "left")[0] > 0.03
    assert np.abs(p(s2, "right") - p(s1, "right")).max() < 0.005
    # neither may drive the other's arm; both errors are typed and non-fatal
    await twist(a, [0, 0, 0.05], arm="left")
    err = await a.next_of(("error",))
    assert (err["code"], err["fatal"]) == ("not_your_arm", False)
    await twist(b, [0, 0, 0.05], arm="right")
    assert (await b.next_of(("error",)))["code"] == "not_your_arm"
    await twist(b, [0, 0, 0.05], arm="middle")
    assert (await b.next_of(("error",)))["code"] == "unknown_arm"
    await a.close()
    await b.close()


async def test_unpairing_mid_episode_keeps_the_other_arm_and_the_demo_consistent(
    plat: tuple[Platform, str],
) -> None:
    platform, url = plat
    a, b, sid = await paired_pair(url, "bea")
    await drive(b, [0.05, 0, 0], 1.0)  # both arms move in this episode
    await drive(a, [0, 0, 0.05], 1.0)
    before = await latest(a)
    await b.send({"type": "leave"})  # mid-episode: the left arm is unpaired
    await b.next_of(("left",))
    back = await a.next_of(("arms",))
    assert back["mine"] == ["right", "left"]  # the first device may drive it again
    episode = before["episode"]
    await drive(a, [0, 0, -0.05], 1.5)  # the right arm keeps running
    after = await latest(a)
    assert after["episode"] == episode  # the same episode goes on
    assert p(before, "right")[2] - p(after, "right")[2] > 0.03
    assert np.abs(p(after, "left") - p(before, "left")).max() < 0.01  # the left arm held still
    await a.send({"type": "end", "success": False})
    end = await a.next_of(("episode_end",), timeout=30)
    assert end["kept"] and end["episode"] == episode
    await a.close()
    await b.close()  # it left the session, not the gateway: open, it would hold the gateway's stop
    demo = await asyncio.to_thread(demo_of, Path(platform.env["COBALT_DATA_DIR"]), TASK, sid, arrays)
    n = demo["n"]
    assert demo["actions"].shape == (n, 14)  # both arms' actions at every step, robot0 first
    events = demo["events"]
    assert [(e["op"], e["arm"]) for e in events] == [("pair", "left"), ("unpair", "left")]
    assert events[0]["user"] == "bea" and events[0]["device"] == "phone"
    cut = events[1]["step"]
    assert 0 <= events[0]["step"] < cut < n
    left, right = demo["robot1_eef_pos"], demo["robot0_eef_pos"]
    assert np.abs(left[cut + 5 :] - left[cut + 5]).max() < 0.01  # unpaired: the left arm holds
    assert right[cut:, 2].max() - right[-1, 2] > 0.03  # while the right arm kept driving down
    assert np.isfinite(demo["actions"]).all()


def arrays(demo: Any) -> dict[str, Any]:
    """What the test reads of a stored two-arm demo."""
    return {
        "n": int(demo.attrs["num_samples"]),
        "events": json.loads(demo.attrs["events"]),
        "actions": demo["actions"][()],
        "robot0_eef_pos": demo["obs/robot0_eef_pos"][()],
        "robot1_eef_pos": demo["obs/robot1_eef_pos"][()],
    }

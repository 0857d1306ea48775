"""What counts as a demo, through the real gateway, worker and Redis (docs/metrics.md, "What counts
as a demo"): `discard` and idle `reset`/`leave` save nothing, what the operator kept is there with
its end reason, `cobalt data stats` breaks the file down by end reason and shows both verdicts, and
a demo always carries its operator and device (also after the queue promoted the session)."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path

import h5py

from tests.conftest import RedisServer
from tests.integration.conftest import Client, make_platform, wait_for
from tests.integration.test_recording import cobalt, scripted_episode


async def _idle_end(c: Client, finish: dict) -> dict:
    """End an episode in which the operator commanded nothing (the arm only settles)."""
    await asyncio.sleep(0.5)
    await c.send(finish)
    return await c.expect("episode_end", timeout=15)


async def test_discard_and_idle_episodes_save_nothing_and_the_rest_keep_their_reason(
    redis_server: RedisServer, tmp_path: Path
) -> None:
    plat = make_platform(redis_server, COBALT_DATA_DIR=str(tmp_path), COBALT_RUN="ep")
    try:
        plat.start_basic(1)
        c = await Client.joined(plat.ws_url, device="keyboard")
        discarded = await scripted_episode(c, [0.05, 0.0, 0.0], 20, {"type": "discard"})
        idle_reset = await _idle_end(c, {"type": "reset"})
        moved_reset = await scripted_episode(c, [0.0, 0.05, 0.0], 20, {"type": "reset"})
        claimed = await scripted_episode(c, [0.0, 0.0, 0.05], 20, {"type": "end", "success": True})
        idle_end = await _idle_end(c, {"type": "end", "success": False})  # the operator chose to keep it
        await asyncio.sleep(0.5)
        await c.send({"type": "leave"})  # an idle episode again: no demo
        await c.expect("left")
        await c.close()
        wait_for(lambda: not list((tmp_path / "journal").glob("*.journal")), 15, "every journal closed")
    finally:
        plat.stop()

    assert (discarded["reason"], discarded["kept"], discarded["demo"]) == ("discard", False, None)
    assert (idle_reset["reason"], idle_reset["kept"], idle_reset["demo"]) == ("reset", False, None)
    assert moved_reset["kept"] and moved_reset["demo"]
    assert claimed["kept"] and claimed["operator_success"] is True
    assert idle_end["kept"] and idle_end["operator_success"] is False

    path = tmp_path / "lift-ep.hdf5"
    with h5py.File(path, "r") as f:
        demos = sorted(f["data"], key=lambda d: int(d.split("_")[1]))
        reasons = [f["data"][d].attrs["end_reason"] for d in demos]
        verdicts = [f["data"][d].attrs.get("metric_operator_success") for d in demos]
    assert demos == [moved_reset["demo"], claimed["demo"], idle_end["demo"]]
    assert reasons == ["reset", "end", "end"] and verdicts[1:] == [1.0, 0.0]

    st = cobalt("data", "stats", str(path), "--json")
    assert st.returncode == 0, st.stderr
    table = json.loads(st.stdout)
    by_reason = {r["end_reason"]: r["demos"] for r in table["end_reason"]}
    assert by_reason == {"reset": 1, "end": 2, "ALL": 3}
    everything = table["task"][-1]
    assert (everything["operator_verdicts"], everything["operator_successes"]) == (2, 1)
    assert "successes" in everything  # the simulator's check, beside the operator's claim
    text = cobalt("data", "stats", str(path)).stdout
    assert "## per end_reason" in text and "operator_successes" in text


async def test_a_command_sent_just_before_discard_does_not_drive_the_next_episode(
    redis_server: RedisServer, tmp_path: Path
) -> None:
    """A key still held when Discard is pressed: its last velocity moved the fresh arm for up to the
    dead-man time, so the new episode had motion and the Leave after it saved a junk demo."""
    plat = make_platform(redis_server, COBALT_DATA_DIR=str(tmp_path), COBALT_RUN="held")
    try:
        plat.start_basic(1)
        c = await Client.joined(plat.ws_url, device="keyboard")
        for _ in range(10):
            c.seq += 1
            twist = {"v": [0.1, 0.0, 0.0], "w": [0.0, 0.0, 0.0]}
            now_ms = time.time() * 1000
            await c.send({"type": "cmd", "seq": c.seq, "t": now_ms, "mode": "twist", "twist": twist})
            await asyncio.sleep(0.05)
        await c.state_after(c.seq)
        await c.send({"type": "discard"})  # no zero velocity first: the key is still down
        discarded = await c.expect("episode_end", timeout=15)
        await asyncio.sleep(0.6)  # past the dead-man time (250 ms) of the last velocity
        await c.send({"type": "leave"})
        await c.expect("left", timeout=15)
        await c.close()
    finally:
        plat.stop()
    assert (discarded["reason"], discarded["kept"]) == ("discard", False)
    fresh = [s for s in c.states if s["episode"] == discarded["episode"] + 1]
    assert len(fresh) >= 5, c.states  # the new episode was watched for a while
    assert {s["seq"] for s in fresh} == {-1}, "a command of the discarded episode drove the new one"
    xs = [s["ee"]["p"][0] for s in fresh]
    assert max(xs) - min(xs) < 0.002, xs  # the arm held still (settling only)
    demos = tmp_path / "lift-held.hdf5"
    if demos.exists():  # the Leave of a still episode keeps nothing
        with h5py.File(demos, "r") as f:
            assert list(f["data"]) == []


async def test_a_session_the_queue_promotes_records_its_operator_and_device(
    redis_server: RedisServer, tmp_path: Path
) -> None:
    """The race of a gamepad join right after a keyboard leave: the queue promoter claimed the slot
    for the waiting session without its user and device, so its demo had neither."""
    plat = make_platform(redis_server, COBALT_DATA_DIR=str(tmp_path), COBALT_RUN="race")
    try:
        plat.start_basic(1)
        a = await Client.joined(plat.ws_url, device="keyboard")
        b = await Client.connect(plat.ws_url)
        b_user = (await b.hello())["user"]
        queued = await b.join(device="gamepad")
        assert queued["type"] == "queued"
        await a.send({"type": "leave"})
        await a.expect("left")
        assigned = await b.expect("assigned")
        assert assigned["slot"] == 0
        end = await scripted_episode(b, [0.04, 0.0, 0.0], 20, {"type": "end", "success": True})
        await b.send({"type": "leave"})
        await b.expect("left")
        await a.close()
        await b.close()
    finally:
        plat.stop()
    with h5py.File(tmp_path / "lift-race.hdf5", "r") as f:
        attrs = f["data"][end["demo"]].attrs
        assert (attrs["device"], attrs["operator"]) == ("gamepad", b_user)

"""The robot worker against franky-sim on loopback, through the real gateway and a real Redis.

franky-sim speaks the libfranka network protocol, so the worker runs the real franky client exactly
as against an arm; only the reflex is injected (franky-sim raises none of its own). The machine is
shared and franky-sim's 1 kHz loop is Python: every assertion is on positions and states, with
generous deadlines, never on timing. The stale-command window is 250 ms here instead of 100 ms
(docs/robot.md): on a loaded 2-core machine a 20 Hz client misses 100 ms often enough to make the
motion tests flicker between holds; the silence and gateway-death tests hold seconds longer.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
import redis

from protocol.keys import PoolKeys
from protocol.registry import Registry
from tests.conftest import RedisServer
from tests.integration.conftest import ROOT, Client, Platform, make_platform, wait_for
from worker.robot.simulator import start_simulator

STATION = "franka"
LIMITS = {"stale_command_ms": 250.0, "stale_video_ms": 1500.0}
MAX_STEP = 0.25 / 20.0  # RobotLimits' default speed per 20 Hz cycle

# franky-sim runs a 1 kHz real-time loop; on a loaded 2-core machine it falls to 0.2-0.3x real time
# and a motion can fail in its planner (a driver fault the test did not ask for). Such a run is
# retried (pytest-rerunfailures) instead of hiding the test: a real regression fails every try.
pytestmark = [pytest.mark.timeout(240), pytest.mark.flaky(reruns=2, reruns_delay=2)]
COUNTS: dict[int, int] = {}  # commands sent per client (drive's i)


class Station:
    def __init__(self, plat: Platform, sim: subprocess.Popen[bytes], host: str) -> None:
        self.plat, self.sim, self.host = plat, sim, host
        self.clients: list[Client] = []  # this test's, closed after it (`_each_test_leaves`)

    def start_worker(self) -> None:
        argv = [
            sys.executable,
            "-m",
            "worker.robot",
            "--station",
            STATION,
            "--robot-host",
            self.host,
            "--dynamics",
            "0.3",
            "--camera",
            "synthetic",
            "--camera-size",
            "64x64",
        ]
        env = {**self.plat.env, "COBALT_ROBOT_LIMITS": json.dumps(LIMITS)}
        # Through the platform's launcher, so `plat.stop()` stops it (SIGINT, then kill) with the rest;
        # its log goes to a file whose tail a failed join quotes (`why_not_assigned`).
        self.log = Path(self.plat.env["COBALT_DATA_DIR"]) / "robot-worker.log"
        self.plat.procs["robot"] = self.plat.processes.spawn("worker robot", argv, env, self.log, cwd=ROOT)
        self.plat.wait_workers(1, task=STATION, timeout=90)

    def restart_worker(self) -> None:
        """A new robot worker, so a new franky connection to the same arm (franky-sim keeps running).

        Rarely franky's control thread stops taking motions: its state keeps the robot clock of that
        moment, every later motion is ignored, and every later test and rerun against that connection
        failed too. A fresh connection drives the arm again."""
        del self.plat.procs["robot"]
        self.plat.processes.stop_named("worker robot", signal.SIGINT, 15)
        self.start_worker()

    def why_not_assigned(self) -> str:
        """What a join that stays queued needs said: the worker process, the pool, the worker's log."""
        proc = self.plat.procs["robot"]
        status = Registry(redis.Redis.from_url(self.plat.redis_url)).status(PoolKeys(STATION, "local"))
        tail = self.log.read_text(errors="replace").splitlines()[-40:]
        return "\n".join(
            [f"robot worker exit code: {proc.poll()}; pool: {status}", "robot worker log (tail):", *tail]
        )

    def reflex(self) -> None:
        os.kill(self.sim.pid, signal.SIGUSR1)

    @contextlib.contextmanager
    def frozen(self) -> Iterator[float]:
        """franky-sim stopped (SIGSTOP) until the block ends, however it ends (SIGCONT); yields when."""
        os.kill(self.sim.pid, signal.SIGSTOP)
        try:
            yield time.time()
        finally:
            self.thaw()

    def thaw(self) -> None:
        os.kill(self.sim.pid, signal.SIGCONT)  # a no-op unless it is stopped

    def latest_state(self) -> dict[str, Any]:
        """The newest state the worker wrote for any session (read from Redis, no gateway needed)."""
        r = redis.Redis.from_url(self.plat.redis_url)
        pool = PoolKeys(STATION, "local")
        sessions = r.hkeys(pool.sessions)
        assert sessions, "no session is assigned"
        ((_, fields),) = r.xrevrange(pool.state(sessions[0].decode()), count=1)
        return json.loads(fields[b"m"])

    def first_state(self, cond: Callable[[dict[str, Any]], bool]) -> dict[str, Any]:
        """The oldest state still in the stream that satisfies `cond` (newest session)."""
        r = redis.Redis.from_url(self.plat.redis_url)
        pool = PoolKeys(STATION, "local")
        (session,) = r.hkeys(pool.sessions)[:1]
        for _, fields in r.xrange(pool.state(session.decode())):
            state = json.loads(fields[b"m"])
            if state.get("type") == "state" and cond(state):
                return state
        raise AssertionError("no such state in the stream")


@pytest.fixture(scope="module")
def station(redis_server: RedisServer) -> Iterator[Station]:
    sim, host = start_simulator()
    plat = make_platform(redis_server)
    st = Station(plat, sim, host)
    try:
        st.start_worker()
        plat.start_gateway()
        yield st
    finally:
        plat.stop()
        sim.terminate()
        sim.wait(20)


@pytest.fixture(autouse=True)
async def _each_test_leaves(station: Station, request: pytest.FixtureRequest) -> AsyncIterator[None]:
    """After each test, passed or failed: its clients leave and the gateway (the last test kills
    it) runs. A failed test used to keep its session (the station's one slot), so every later test
    and every rerun queued for it and failed too. The worker's log lines of the test are printed:
    pytest shows them with a failure. After a failure the next test (or rerun) gets a new robot
    worker: the failure may have been franky's connection (`Station.restart_worker`)."""
    start = station.log.stat().st_size
    yield
    station.thaw()  # franky-sim runs again, whatever a freezing test left (its own `finally` thaws it)
    with station.log.open("rb") as fh:
        fh.seek(start)
        print("robot worker log during the test:\n" + fh.read().decode(errors="replace"))
    last = station.clients[0].states[-40:] if station.clients else []
    clocks = [s["robot"]["time"] for s in last if s.get("robot")]
    if len(clocks) > 1 and min(clocks) == max(clocks):
        print(f"the arm's clock stood at {clocks[0]} s in the test's last {len(clocks)} states")
    for client in station.clients:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(leave(client), 5)
        with contextlib.suppress(Exception):
            await client.close()
    station.clients.clear()
    if getattr(request.node, "failed", False):
        station.restart_worker()
    if station.plat.procs["gateway"].poll() is not None:
        station.plat.start_gateway()


async def join(station: Station) -> Client:
    client = await Client.connect(station.plat.ws_url)
    station.clients.append(client)
    await client.hello()
    msg = await client.join(task=STATION, device="phone")
    if msg["type"] == "queued":  # the previous test's session is still being released
        try:
            msg = await client.expect("assigned", timeout=30)
        except TimeoutError:
            raise AssertionError(f"queued for 30 s, never assigned\n{station.why_not_assigned()}") from None
    assert msg["type"] == "assigned", msg
    assert msg["task_info"]["robot"] == "franka"
    return client


async def leave(client: Client) -> None:
    await client.send({"type": "leave"})
    await client.expect("left")
    await client.close()


async def drive(
    client: Client, seconds: float, command: Callable[[int], Awaitable[None]] | None
) -> list[dict]:
    """Send `command(i)` at 20 Hz (or nothing) for `seconds`; returns the states received meanwhile.

    i counts the commands sent on this client so far, so a trajectory continues across calls."""
    start = len(client.states)
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if command is not None:
            await command(COUNTS.get(id(client), 0))
            COUNTS[id(client)] = COUNTS.get(id(client), 0) + 1
        with contextlib.suppress(TimeoutError):
            await client.expect("__none__", timeout=0.05)  # collects states for 50 ms
    return client.states[start:]


async def wait_state(
    client: Client,
    cond: Callable[[dict], bool],
    what: str,
    timeout: float = 20.0,
    command: Callable[[int], Awaitable[None]] | None = None,
) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for s in await drive(client, 0.25, command):
            if cond(s):
                return s
    raise AssertionError(f"no state with {what} within {timeout} s; last: {client.states[-1:]}")


def ee(state: dict) -> np.ndarray:
    return np.array(state["ee"]["p"])


async def twist(client: Client, v: list[float]) -> None:
    client.seq += 1
    await client.send(
        {
            "type": "cmd",
            "seq": client.seq,
            "t": time.time() * 1000,
            "mode": "twist",
            "twist": {"v": v, "w": [0.0, 0.0, 0.0]},
        }
    )


async def settle(client: Client, command: Callable[[int], Awaitable[None]] | None = None) -> dict:
    """Wait until the arm stops moving (two states 0.5 s apart within 1 mm); returns the last.

    Silence holds the arm where it is, on its way; an operator who wants it to arrive keeps the
    device still and engaged, i.e. keeps sending `command` (the last pose or a zero twist)."""
    prev = await wait_state(client, lambda s: True, "any state", command=command)
    for _ in range(40):
        states = await drive(client, 0.5, command)
        if states and np.linalg.norm(ee(states[-1]) - ee(prev)) < 1e-3:
            return states[-1]
        prev = states[-1] if states else prev
    raise AssertionError("the arm never came to rest")


async def test_pose_commands_move_the_arm_as_in_simulation(station: Station) -> None:
    client = await join(station)
    start = await settle(client)
    assert start["hold"] == "no_command"

    async def ramp(i: int) -> None:
        await client.pose([min(0.05, 0.002 * i), 0.0, -min(0.03, 0.001 * i)])

    await drive(client, 3.0, ramp)
    end = await wait_state(
        client,
        lambda s: np.linalg.norm(ee(s) - ee(start) - [0.05, 0.0, -0.03]) < 0.01,
        "the arm 5 cm forward and 3 cm down",
        command=ramp,
    )
    assert end["hold"] is None and not end["cutoff"]
    assert end["robot"]["mode"] in ("move", "idle") and end["robot"]["time"] > start["robot"]["time"]
    await leave(client)


async def test_twist_commands_move_the_arm(station: Station) -> None:
    client = await join(station)
    start = await settle(client)
    await drive(client, 1.0, lambda i: twist(client, [0.0, 0.04, 0.0]))
    end = await settle(client, lambda i: twist(client, [0.0, 0.0, 0.0]))
    dy = ee(end)[1] - ee(start)[1]
    assert 0.015 < dy < 0.08, f"moved {dy:.3f} m in y for 0.04 m/s over ~1 s"
    assert abs(ee(end)[0] - ee(start)[0]) < 0.02  # the arm may still be settling from the last test
    await leave(client)


async def test_a_three_times_jump_trips_the_cut_off(station: Station) -> None:
    client = await join(station)
    await settle(client)
    await drive(client, 0.5, lambda i: client.pose([0.0, 0.0, 0.0]))
    await client.pose([3.5 * MAX_STEP, 0.0, 0.0])  # one command, 3.5x the per-cycle limit away
    tripped = await wait_state(
        client,
        lambda s: s["cutoff"],
        "the cut-off tripped",
        command=lambda i: client.pose([3.5 * MAX_STEP + 0.0005 * i, 0.0, 0.0]),
    )
    assert tripped["hold"] == "cutoff"
    held = await settle(client)
    await drive(client, 1.0, lambda i: client.pose([3.5 * MAX_STEP + 0.001 * i, 0.0, 0.0]))
    assert np.linalg.norm(ee(client.states[-1]) - ee(held)) < 0.005, "a cut-off arm followed the device"
    released = await wait_state(
        client,
        lambda s: not s["cutoff"],
        "the cut-off released",
        command=lambda i: client.pose([0.0, 0.0, 0.0], engaged=False),
    )
    assert released["hold"] is None
    await leave(client)


async def test_silence_holds_the_arm(station: Station) -> None:
    client = await join(station)
    await settle(client)
    await drive(client, 1.0, lambda i: client.pose([0.002 * i, 0.0, 0.0]))
    held = await wait_state(client, lambda s: s["hold"] == "stale_command", "a stale-command hold")
    rest = await settle(client)
    later = await drive(client, 1.5, None)
    assert all(s["hold"] == "stale_command" for s in later)
    assert np.linalg.norm(ee(later[-1]) - ee(rest)) < 0.002
    assert held["seq"] == client.seq
    await leave(client)


async def test_a_hold_stops_the_arm_where_it_is(station: Station) -> None:
    """Silence mid-motion: the arm brakes where it is instead of running on to its last target."""
    client = await join(station)
    start = await settle(client)
    k0 = COUNTS.get(id(client), 0)

    async def fast(i: int) -> None:  # 0.1 m/s back (the other tests drift forward): the arm trails
        await client.pose([-min(0.08, 0.005 * (i - k0)), 0.0, 0.0])

    await drive(client, 0.8, fast)
    held = await wait_state(client, lambda s: s["hold"] == "stale_command", "a stale-command hold")
    rest = await settle(client)
    travel = float(np.linalg.norm(ee(rest) - ee(held)))
    print(f"travel after the hold: {1000 * travel:.1f} mm")  # pytest -s shows it (docs/robot.md)
    assert travel < 0.005, f"the arm went on {1000 * travel:.1f} mm after the hold"
    assert ee(rest)[0] - ee(start)[0] < -0.005, "the arm never moved: nothing was stopped"
    # Control resumes from where it stopped (no fault from preempting the stop motion).
    k1 = COUNTS.get(id(client), 0)
    moved = await settle(
        client, lambda i: client.pose([-min(0.1, 0.005 * (i - k0)), -min(0.02, 0.001 * (i - k1)), 0.0])
    )
    assert moved["fault"] is None and ee(moved)[1] < ee(rest)[1] - 0.01, "control did not resume"
    await leave(client)


async def pose_seen(client: Client, p: list[float], frame: int) -> None:
    """A pose command that reports the newest video frame the operator saw (a worker tick)."""
    client.seq += 1
    await client.send(
        {
            "type": "cmd",
            "seq": client.seq,
            "t": time.time() * 1000,
            "mode": "pose",
            "pose": {"p": p, "q": [1, 0, 0, 0]},
            "engaged": True,
            "frame": frame,
        }
    )


async def test_the_operators_frozen_video_holds_the_arm(station: Station) -> None:
    """The client reports its newest frame; this one stands in the newest state's tick for it (the
    worker stamps each cycle's frame with that cycle's tick), then freezes it."""
    client = await join(station)
    await settle(client)

    def newest() -> int:
        return int(client.states[-1]["tick"]) if client.states else -1

    k0 = COUNTS.get(id(client), 0)

    def push(i: int) -> list[float]:
        return [0.0, min(0.03, 0.001 * (i - k0)), 0.0]

    live = await wait_state(
        client,
        lambda s: s["hold"] is None,
        "control with fresh video",
        command=lambda i: pose_seen(client, push(i), newest()),
    )
    frozen = newest()
    held = await wait_state(
        client,
        lambda s: s["hold"] == "stale_video",
        "a stale-video hold once the operator's picture froze",
        command=lambda i: pose_seen(client, push(i), frozen),
    )
    assert held["tick"] > live["tick"]
    rest = await settle(client)
    states = await drive(client, 1.0, lambda i: pose_seen(client, push(i), frozen))
    assert all(s["hold"] == "stale_video" for s in states)
    assert np.linalg.norm(ee(states[-1]) - ee(rest)) < 0.005, "the arm followed a blind operator"
    await wait_state(
        client,
        lambda s: s["hold"] is None,
        "control again once the picture plays",
        command=lambda i: pose_seen(client, push(i), newest()),
    )
    await leave(client)


async def test_estop_stops_the_arm_until_reset(station: Station) -> None:
    client = await join(station)
    start = await settle(client)

    async def away(i: int) -> None:
        await client.pose([0.0, 0.002 * i, 0.0])

    await drive(client, 0.8, away)
    await client.send({"type": "estop"})
    stopped = await wait_state(client, lambda s: s["estop"], "estop applied", command=away)
    assert stopped["hold"] == "estop" and stopped["recover"] == "send reset"
    rest = await settle(client)
    states = await drive(client, 1.5, away)  # the operator keeps pushing
    assert all(s["estop"] for s in states)
    assert np.linalg.norm(ee(states[-1]) - ee(rest)) < 0.002, "the arm moved while stopped"
    assert np.linalg.norm(ee(rest) - ee(start)) < 0.06  # it stopped on its way, not at the far end
    await client.send({"type": "reset"})
    resumed = await wait_state(
        client,
        lambda s: not s["estop"] and s["fault"] is None and s["episode"] == stopped["episode"] + 1,
        "estop cleared by reset",
    )
    assert resumed["recover"] is None
    base = ee(await settle(client))
    # Re-centre the device (clutch released), as an operator does: the pose it was pushing to during
    # the stop is far from where it now starts, and engaging straight from there is a jump (cut-off).
    await drive(client, 0.3, lambda i: client.pose([0.0, 0.0, 0.0], engaged=False))
    k0 = COUNTS.get(id(client), 0)
    moved = await settle(client, lambda i: client.pose([0.0, -min(0.02, 0.001 * (i - k0)), 0.0]))
    assert ee(moved)[1] < base[1] - 0.01, "control did not resume after reset"
    await leave(client)


async def test_a_driver_reflex_is_reported_and_recovered(station: Station) -> None:
    client = await join(station)
    await settle(client)

    async def wiggle(i: int) -> None:
        await client.pose([0.0, 0.0, 0.01 * np.sin(i / 5.0)])

    await drive(client, 0.6, wiggle)
    station.reflex()
    faulted = await wait_state(
        client, lambda s: s["fault"] is not None, "the reflex reported", command=wiggle
    )
    assert "cartesian_reflex" in faulted["fault"]["errors"] or "reflex" in faulted["fault"]["message"]
    assert faulted["hold"] == "fault" and faulted["recover"] == "send reset"
    await client.send({"type": "reset"})
    recovered = await wait_state(
        client, lambda s: s["fault"] is None and s["hold"] != "fault", "recovery", command=wiggle
    )
    assert recovered["robot"]["mode"] != "reflex"
    base = ee(await settle(client))
    k0 = COUNTS.get(id(client), 0)
    moved = await settle(client, lambda i: client.pose([min(0.02, 0.001 * (i - k0)), 0.0, 0.0]))
    assert ee(moved)[0] > base[0] + 0.01, "control did not resume after recovery"
    await leave(client)


async def test_a_frozen_arm_is_shown_as_a_fault_and_reset_recovers_it(station: Station) -> None:
    """franky-sim stopped (SIGSTOP) while the operator drives: the operator sees a fault with the
    recovery action within a couple of seconds, not a frozen arm with no word; after SIGCONT, `reset`
    recovers it on a new connection and the arm follows commands again.

    Under SIGSTOP franky's state keeps the clock of that moment while a motion runs (the core's
    `stale_state` after 500 ms), and its next read of the arm or the hand times out after 1 s
    (libfranka's NetworkException: `disconnected`); either one may be what the operator sees first
    (with the hand, as here, its first read under SIGSTOP blocks for that 1 s: `disconnected`;
    test_robot_shell.py freezes a station without it to see `stale_state`). That connection never
    comes back by itself, even after SIGCONT: only a new one drives the arm."""
    client = await join(station)
    await settle(client)

    async def wiggle(i: int) -> None:
        await client.pose([0.0, 0.0, 0.01 * np.sin(i / 5.0)])

    await drive(client, 0.6, wiggle)
    with station.frozen() as stopped_at:
        faulted = await wait_state(
            client, lambda s: s["fault"] is not None, "the frozen arm reported", timeout=10, command=wiggle
        )
        shown_after = faulted["t_applied"] / 1000.0 - stopped_at  # on the worker's clock (this host's)
        print(f"fault shown {shown_after:.2f} s after SIGSTOP: {faulted['fault']}")  # pytest -s
        assert faulted["fault"]["mode"] in ("stale_state", "disconnected"), faulted["fault"]
        assert faulted["hold"] == "fault" and faulted["recover"] == "send reset"
        assert faulted["fault"]["recover"] == "send reset"
        assert shown_after < 3.0, f"the frozen arm was reported only after {shown_after:.1f} s"
        held = await drive(client, 1.0, wiggle)  # still frozen: held, whatever the operator sends
        assert held and all(s["hold"] == "fault" for s in held)
    await drive(client, 0.5, wiggle)  # running again, but franky's connection stays dead until reset
    assert client.states[-1]["hold"] == "fault"
    await client.send({"type": "reset"})
    recovered = await wait_state(
        client, lambda s: s["fault"] is None and s["hold"] != "fault", "recovery", command=wiggle
    )
    assert recovered["robot"]["mode"] not in ("disconnected", "stale_state")
    later = await drive(client, 1.0, wiggle)
    clocks = [s["robot"]["time"] for s in later]
    assert len(set(clocks)) > 1, "the arm's clock stands still after the recovery"
    base = ee(await settle(client))
    k0 = COUNTS.get(id(client), 0)
    moved = await settle(client, lambda i: client.pose([min(0.02, 0.001 * (i - k0)), 0.0, 0.0]))
    assert ee(moved)[0] > base[0] + 0.01, "control did not resume after the recovery"
    await leave(client)


async def test_the_episodes_are_recorded_with_the_robots_state_and_clock(station: Station) -> None:
    client = await join(station)
    await drive(client, 1.0, lambda i: client.pose([0.0, 0.0, 0.0]))
    await client.send({"type": "end", "success": True})
    await client.expect("episode_end", timeout=30)
    await leave(client)
    files = list(Path(station.plat.env["COBALT_DATA_DIR"]).glob(f"{STATION}-*.hdf5"))
    assert files, "no dataset written"

    def readable() -> bool:  # the worker may still be writing the episode the leave ended
        try:
            h5py.File(files[0], "r").close()
        except BlockingIOError:
            return False
        return True

    wait_for(readable, 20, "the dataset free to read")
    with h5py.File(files[0], "r") as f:
        # The episode this test ended (a step of the next one may be recorded before the leave).
        ended = [d for d in f["data"].values() if d.attrs["end_reason"] == "end"]
        assert ended, "the ended episode is not in the dataset"
        demo = ended[-1]
        robot_time = demo["obs"]["robot_time"][:, 0]
        assert demo["obs"]["robot0_joint_pos"].shape[1] == 7
        assert np.all(np.diff(robot_time) >= 0) and robot_time[-1] > robot_time[0]


async def test_the_gateway_dying_holds_the_arm(station: Station) -> None:
    client = await join(station)
    await settle(client)
    await drive(client, 1.0, lambda i: client.pose([0.0, 0.0, 0.002 * i]))  # moving when it dies
    station.plat.procs["gateway"].kill()

    at_hold: list[dict[str, Any]] = []

    def held() -> bool:  # the stream keeps ~3 s of states: catch the hold's first one while it is there
        with contextlib.suppress(AssertionError):
            at_hold.append(station.first_state(lambda s: s["hold"] == "stale_command"))
        return bool(at_hold)

    wait_for(held, 20, "the arm held after the gateway died")
    # The arm stops where it was when the hold began (it no longer runs on to its last target).
    time.sleep(2.0)
    first = station.latest_state()
    time.sleep(1.5)
    last = station.latest_state()
    assert last["tick"] > first["tick"] and last["hold"] == "stale_command"
    assert np.linalg.norm(ee(last) - ee(first)) < 0.003, "the arm moved after the gateway died"
    travel = float(np.linalg.norm(ee(last) - ee(at_hold[0])))
    print(f"travel after the hold: {1000 * travel:.1f} mm")  # pytest -s shows it (docs/robot.md)
    assert travel < 0.005, f"the arm went on {1000 * travel:.1f} mm after the hold"

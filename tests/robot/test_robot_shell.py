"""The robot worker's shell in-process, against franky-sim and a real Redis, with no gateway: the
test writes the control stream and the command key as the gateway would, so it can freeze the camera
and stop Redis underneath a live session. Positions and states only; generous deadlines."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Iterator

import msgspec
import numpy as np
import pytest
import redis

from protocol.keys import PoolKeys
from protocol.messages import Pose, SessionCommand
from protocol.settings import Settings
from tests.conftest import RedisServer
from tests.integration.conftest import own_database, wait_for
from worker.robot.camera import SyntheticCamera
from worker.robot.franka import FrankaDriver
from worker.robot.limits import RobotLimits
from worker.robot.service import RobotWorker
from worker.robot.simulator import start_simulator

pytestmark = pytest.mark.timeout(240)
POOL = PoolKeys("bench-arm", "local")
SESSION = "shell-session"


class Harness:
    def __init__(self, server: RedisServer, tmp: str, gripper: bool = True) -> None:
        self.server = server
        self.sim, host = start_simulator()
        url = own_database(server)
        self.r = redis.Redis.from_url(url)
        settings = Settings(redis_url=url, data_dir=tmp, heartbeat_ttl_ms=1500, heartbeat_interval_s=0.3)
        self.camera = SyntheticCamera(32, 32)
        limits = RobotLimits(stale_command_ms=250.0, stale_video_ms=800.0)
        self.worker = RobotWorker(
            settings,
            POOL.task,
            POOL.region,
            FrankaDriver(host, dynamics=0.3, gripper=gripper),
            limits,
            self.camera,
            worker_id="arm-1",
        )
        self.thread = threading.Thread(target=self.worker.run, daemon=True)
        self.thread.start()
        wait_for(lambda: self.r.hexists(POOL.capacity, "arm-1"), 60, "the robot worker registered")
        self.seq = 0

    def attach(self) -> None:
        self.r.hset(POOL.sessions, SESSION, "arm-1:0")  # what a claim writes, so the publish fence passes
        self.r.xadd(POOL.control("arm-1"), {"op": "attach", "slot": 0, "session": SESSION, "user": "u"})

    def pose(self, p: list[float]) -> None:
        self.seq += 1
        now = time.time() * 1000
        cmd = SessionCommand(self.seq, now, now, "pose", Pose(p, [1.0, 0.0, 0.0, 0.0]), engaged=True)
        self.r.set(POOL.cmd(SESSION), msgspec.json.encode(cmd))

    def state(self) -> dict:
        entries = self.r.xrevrange(POOL.state(SESSION), count=1)
        assert entries, "no state yet"
        return json.loads(entries[0][1][b"m"])

    def drive(self, seconds: float, p: list[float] | None = None) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if p is not None:
                self.pose(p)
            time.sleep(0.05)

    def close(self) -> None:
        self.worker.stop_event.set()
        self.thread.join(30)
        self.sim.terminate()
        self.sim.wait(20)


@pytest.fixture
def harness(redis_server: RedisServer, tmp_path: object) -> Iterator[Harness]:
    h = Harness(redis_server, str(tmp_path))
    try:
        yield h
    finally:
        if h.server.proc is None:
            h.server.start()
        h.close()


def until(h: Harness, cond: object, what: str, p: list[float] | None = None, timeout: float = 20) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        h.drive(0.1, p)
        try:
            s = h.state()
        except (AssertionError, redis.RedisError):
            continue
        if cond(s):  # type: ignore[operator]
            return s
    raise AssertionError(f"no state with {what}; last {h.state()}")


def test_a_frozen_camera_locks_control_out_until_it_delivers_again(harness: Harness) -> None:
    h = harness
    h.attach()
    until(h, lambda s: s["hold"] is None, "control", p=[0.0, 0.0, 0.0])
    h.camera.frozen = True
    locked = until(h, lambda s: s["hold"] == "stale_video", "the video lockout", p=[0.0, 0.0, 0.0])
    at = np.array(locked["ee"]["p"])
    for i in range(20):  # the operator keeps pushing while the picture is frozen
        h.drive(0.05, [0.0, 0.001 * i, 0.0])
    s = h.state()
    assert s["hold"] == "stale_video" and np.linalg.norm(np.array(s["ee"]["p"]) - at) < 0.003
    h.camera.frozen = False
    until(h, lambda s: s["hold"] is None, "control back with the video", p=[0.0, 0.02, 0.0])


def test_losing_redis_holds_the_arm_and_the_station_comes_back(harness: Harness) -> None:
    h = harness
    h.attach()
    until(h, lambda s: s["hold"] is None, "control", p=[0.0, 0.0, 0.0])
    for i in range(20):
        h.drive(0.05, [0.0, 0.0, 0.001 * i])  # moving when Redis goes
    h.server.stop()
    wait_for(
        lambda: h.worker.core.hold is not None and h.worker.core.hold.value == "link_lost",
        20,
        "the worker holding on the lost link",
    )
    time.sleep(0.5)
    assert h.worker.reading is not None
    first = h.worker.reading.ee_pos.copy()
    time.sleep(1.5)
    assert h.worker.core.hold.value == "link_lost"
    assert np.linalg.norm(h.worker.reading.ee_pos - first) < 0.003, "the arm moved without Redis"
    h.server.start()  # an empty Redis: the worker re-registers, its slot free again
    wait_for(lambda: h.r.hexists(POOL.capacity, "arm-1"), 30, "the robot worker registered again")


def test_a_frozen_arm_state_is_a_stale_state_fault_and_reset_reconnects(
    redis_server: RedisServer, tmp_path: object
) -> None:
    """franky-sim frozen (SIGSTOP) mid-motion: franky's state keeps the clock of that moment for 1 s
    (libfranka's UDP timeout) before the connection is lost, so the core's clock check is what tells
    the operator first (`stale_state`, 500 ms). The station runs without its hand here: with it, the
    hand's first read under SIGSTOP blocks for 1 s and reports the connection lost before the clock
    check can trip (`disconnected`: tests/robot/test_franka_sim.py covers that case)."""
    h = Harness(redis_server, str(tmp_path), gripper=False)
    stopped = False
    try:
        h.attach()
        until(h, lambda s: s["hold"] is None, "control", p=[0.0, 0.0, 0.0])

        def ramp(k: int) -> list[float]:  # a steady 5 cm/s: franky's motion never finishes meanwhile
            return [0.0, -0.0025 * k, 0.0]

        k = 0
        while k < 20 or h.worker.reading is None or h.worker.reading.mode != "move":
            assert k < 120, "franky's motion never ran"
            h.drive(0.05, ramp(k))
            k += 1
        os.kill(h.sim.pid, signal.SIGSTOP)
        stopped, stopped_at = True, time.time()
        for i in range(k, k + 40):
            h.drive(0.05, ramp(i))
            if h.worker.core.fault is not None:
                break
        fault = h.worker.core.fault
        assert fault is not None, "no fault within 2 s of the freeze"
        assert fault["mode"] == "stale_state", fault
        faulted = until(h, lambda s: s["fault"] is not None, "the fault published")
        print(f"stale_state shown {faulted['t_applied'] / 1000.0 - stopped_at:.2f} s after SIGSTOP")
        assert faulted["fault"]["mode"] == "stale_state" and faulted["hold"] == "fault"
        os.kill(h.sim.pid, signal.SIGCONT)
        stopped = False
        h.r.xadd(POOL.control("arm-1"), {"op": "reset", "slot": 0, "session": SESSION})
        # (the reset ends the episode: its episode_end goes to the same stream)
        cleared = until(
            h, lambda s: s.get("fault", 1) is None, "the fault cleared by reset", p=[0.0, 0.0, 0.0]
        )
        assert cleared["robot"]["mode"] != "disconnected"
        start = until(h, lambda s: s.get("hold", 1) is None, "control again", p=[0.0, 0.0, 0.0])
        moved = until(
            h,
            lambda s: s.get("type") == "state" and s["ee"]["p"][2] > start["ee"]["p"][2] + 0.01,
            "the arm moving on commands again",
            p=[0.0, 0.0, 0.02],
        )
        assert moved["robot"]["time"] != faulted["robot"]["time"]
    finally:
        if stopped:
            os.kill(h.sim.pid, signal.SIGCONT)
        h.close()

"""The robot worker's shell in-process, against franky-sim and a real Redis, with no gateway: the
test writes the control stream and the command key as the gateway would, so it can freeze the camera
and stop Redis underneath a live session. Positions and states only; generous deadlines."""

from __future__ import annotations

import json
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
    def __init__(self, server: RedisServer, tmp: str) -> None:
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
            FrankaDriver(host, dynamics=0.3),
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

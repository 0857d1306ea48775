"""A robot station's demos go to the same durable storage as the simulation workers' (storage.url):
the robot worker in-process, driving franky-sim, with a real Redis and a real S3-protocol server
(moto, tests/s3_server.py). The test plays the gateway (control stream, command key) as
tests/robot/test_robot_shell.py does. What must hold: a kept episode becomes one object in the
bucket, nothing stays on the host, `pull` reads it back with the arm's joint state and clock; an
episode that ends while the store is down keeps its journal and is stored once the store is back."""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import h5py
import msgspec
import numpy as np
import pytest
import redis

from dataset.storage import list_objects, pull
from protocol.keys import PoolKeys
from protocol.messages import Pose, SessionCommand
from protocol.settings import Settings
from tests.conftest import RedisServer
from tests.integration.conftest import own_database, wait_for
from tests.s3_server import S3Server
from worker.robot.franka import FrankaDriver
from worker.robot.limits import RobotLimits
from worker.robot.service import RobotWorker
from worker.robot.simulator import start_simulator

pytestmark = pytest.mark.timeout(240)
POOL = PoolKeys("store-arm", "local")
WORKER = "arm-store-1"


class Station:
    """franky-sim and one robot worker whose Settings name the bucket as storage_url."""

    def __init__(self, server: RedisServer, data_dir: Path, storage_url: str) -> None:
        self.sim, host = start_simulator()
        url = own_database(server)
        self.r = redis.Redis.from_url(url)
        self.data_dir, self.url = data_dir, storage_url
        settings = Settings(
            redis_url=url,
            data_dir=str(data_dir),
            storage_url=storage_url,
            heartbeat_ttl_ms=1500,
            heartbeat_interval_s=0.3,
        )
        limits = RobotLimits(stale_command_ms=250.0)  # the loaded machine, as in the other robot tests
        self.worker = RobotWorker(
            settings, POOL.task, POOL.region, FrankaDriver(host, dynamics=0.3), limits, worker_id=WORKER
        )
        self.thread = threading.Thread(target=self.worker.run, daemon=True)
        self.thread.start()
        wait_for(lambda: self.r.hexists(POOL.capacity, WORKER), 60, "the robot worker registered")
        self.seq = 0
        self.session = ""

    def attach(self, session: str) -> None:
        self.session = session
        self.r.hset(POOL.sessions, session, f"{WORKER}:0")  # what a claim writes: the publish fence passes
        self.r.xadd(POOL.control(WORKER), {"op": "attach", "slot": 0, "session": session, "user": "ana"})

    def control(self, op: str, **fields: str) -> None:
        self.r.xadd(POOL.control(WORKER), {"op": op, "slot": 0, "session": self.session, **fields})

    def messages(self) -> list[dict]:
        return [json.loads(f[b"m"]) for _, f in self.r.xrange(POOL.state(self.session))]

    def pose(self, p: list[float]) -> None:
        self.seq += 1
        now = time.time() * 1000
        cmd = SessionCommand(self.seq, now, now, "pose", Pose(p, [1.0, 0.0, 0.0, 0.0]), engaged=True)
        self.r.set(POOL.cmd(self.session), msgspec.json.encode(cmd))

    def demonstrate(self) -> None:
        """Take control, then move the target 2 cm along y over ~1 s (a demo worth keeping)."""
        deadline = time.monotonic() + 30
        while not any(m.get("type") == "state" and m["hold"] is None for m in self.messages()[-5:]):
            assert time.monotonic() < deadline, f"no control; last {self.messages()[-1:]}"
            self.pose([0.0, 0.0, 0.0])
            time.sleep(0.05)
        for i in range(21):
            self.pose([0.0, 0.001 * i, 0.0])
            time.sleep(0.05)

    def end_and_leave(self) -> None:
        """The operator's `end` with success (a new episode starts), then leaving (that one, idle, is
        no demo): afterwards no episode is open, so every journal left is one not yet stored."""
        self.control("end", operator_success="1")
        self.control("detach")

    def journals(self) -> list[Path]:
        return sorted((self.data_dir / "journal").glob("*.journal"))

    def close(self) -> None:
        self.worker.stop_event.set()
        self.thread.join(60)
        self.sim.terminate()
        self.sim.wait(20)


@pytest.fixture(scope="module")
def s3() -> Iterator[S3Server]:
    server = S3Server()
    yield server
    server.stop()


@pytest.fixture
def station(
    redis_server: RedisServer, s3: S3Server, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> Iterator[Station]:
    bucket = s3.bucket(monkeypatch)  # COBALT_STORAGE_OPTIONS: the worker's store reads it as in a pod
    st = Station(redis_server, tmp_path / "host", bucket)
    try:
        yield st
    finally:
        if s3.server is None:
            s3.start()
        st.close()


def stored(url: str) -> list[str]:
    return [p for p in list_objects(url)[1] if f"/episodes/{POOL.task}/" in p]


def test_a_robot_demo_is_stored_in_the_bucket_and_pulled_with_the_arms_state(
    station: Station, tmp_path: Path
) -> None:
    st, url = station, station.url
    st.attach("store-1")
    st.demonstrate()
    st.end_and_leave()

    def summaries() -> list[dict]:
        return [m for m in st.messages() if m["type"] == "episode_end"]

    wait_for(lambda: len(summaries()) == 2, 60, "both episodes' summaries")
    summary, idle = summaries()
    assert summary["kept"] and summary["operator_success"] is True, summary
    assert not idle["kept"] and idle["reason"] == "leave", idle
    (obj,) = stored(url)
    assert obj.endswith(summary["demo"])  # the object the operator was told about
    wait_for(lambda: not st.journals(), 20, "the journals to go")  # deleted once the store confirmed
    assert not list(st.data_dir.glob("*.hdf5")), "the demo was (also) written to the host path"

    out = tmp_path / "pulled.hdf5"
    assert pull(url, out, progress=False)["added"] == 1
    with h5py.File(out, "r") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        assert env_args["env_kwargs"]["robot"] == "franka"
        (demo,) = f["data"].values()
        assert demo.attrs["operator"] == "ana" and demo.attrs["end_reason"] == "end"
        assert demo["obs"]["robot0_joint_pos"].shape[1] == 7
        robot_time = demo["obs"]["robot_time"][:, 0]
        assert robot_time[-1] > robot_time[0] and np.all(np.diff(robot_time) >= 0)
        y = demo["actions"][:, 1]
        assert y.max() - y.min() > 0.01, "the commanded target did not move 2 cm along y"


def test_an_episode_ended_while_the_store_is_down_is_stored_once_it_is_back(
    station: Station, s3: S3Server, caplog: pytest.LogCaptureFixture
) -> None:
    st, url = station, station.url
    st.attach("store-2")
    st.demonstrate()
    s3.stop()
    with caplog.at_level(logging.ERROR, logger="cobalt.worker.recorder"):
        st.end_and_leave()
        wait_for(
            lambda: any("its journal stays" in r.getMessage() for r in caplog.records),
            90,
            "the upload to give up (its retries spent)",
        )
    # The idle episode's journal goes (after the failed commit, on the same thread); the failed one stays.
    wait_for(lambda: len(st.journals()) == 1, 20, "the idle episode's journal to go")
    s3.start()  # the store is back: the station's periodic sweep stores it, no operator involved
    wait_for(lambda: len(stored(url)) == 1, 60, "the sweep to store the episode")
    wait_for(lambda: not st.journals(), 20, "the journal to go once stored")

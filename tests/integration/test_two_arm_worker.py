"""A two-arm task through the worker shell with real Redis and a real recorder: the worker reads one
command key per arm, publishes every arm's state, and records a robomimic two-arm demo (robot0_* and
robot1_* observations, robot0-then-robot1 actions, per-arm metrics) that replays exactly and exports
to LeRobot with named dimensions. The scripted expert drives it from the state messages alone, as a
client would. (The gateway's per-arm routing is issue 16's other half; here the test writes the keys
the gateway writes: `PoolKeys.cmd(session, "")` for the first arm, `cmd(session, "left")`.)"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import msgspec
import numpy as np
import redis

from dataset.lerobot import export_lerobot
from dataset.robomimic import read_demos
from protocol.keys import PoolKeys
from protocol.messages import Pose, SessionCommand, State, session_command_encoder
from protocol.registry import Registry
from protocol.settings import Settings
from protocol.streams import ControlMessage
from worker.engine import VectorEnv
from worker.experts.base import Observation
from worker.experts.two_arm import TwoArmLiftExpert
from worker.recorder import Recorder
from worker.replay import Replayer
from worker.service import WorkerService
from worker.tasks import get_task, timestep_of

POOL = PoolKeys("two_arm_lift", "inproc2")


def _command(c, seq: int) -> bytes:
    return session_command_encoder.encode(
        SessionCommand(
            seq=seq,
            t_sent=1.0,
            t_recv=2.0,
            mode="pose",
            pose=Pose([float(x) for x in c.pos], [float(x) for x in c.quat]),
            engaged=True,
            gripper_closed=c.gripper_closed,
        )
    )


def test_the_expert_lifts_the_pot_through_the_worker_and_the_demo_replays(
    redis_url: str, tmp_path: Path
) -> None:
    client = redis.Redis.from_url(redis_url)
    task = get_task("two_arm_lift")
    env = VectorEnv(task, 2, threads=1)
    env_kwargs = {"substeps": task.substeps, "timestep": timestep_of(task), "engine": env.engine}
    recorder = Recorder(
        tmp_path, task.name, POOL.region, "test", env.model_xml(), env_kwargs, 2, model=env.stored_model()
    )
    service = WorkerService(
        Settings(redis_url=redis_url), task, POOL, client, env, worker_id="w2", recorder=recorder
    )
    ends: list[dict] = []
    try:
        service.register()
        assert Registry(client).claim(POOL, "s1").status == "assigned"
        slot = int(client.hget(POOL.sessions, "s1").decode().rsplit(":", 1)[1])
        service.step_once()  # attach
        expert = TwoArmLiftExpert(seed=3)
        states: list[State] = []
        for seq in range(1, 200):
            _, fields = client.xrevrange(POOL.state("s1"), count=1)[0]
            raw = msgspec.json.decode(fields[b"m"])
            obs = Observation.from_state(raw, task.objects)
            cmd = expert.act(obs)
            right, left = cmd.arms
            client.set(POOL.cmd("s1"), _command(right, seq))  # the first arm: today's key
            client.set(POOL.cmd("s1", "left"), _command(left, seq))
            service.step_once()
            _, fields = client.xrevrange(POOL.state("s1"), count=1)[0]
            states.append(msgspec.json.decode(fields[b"m"], type=State))
            if states[-1].success and cmd.done:
                break
        last = states[-1]
        assert last.success and last.stage == 3, (len(states), last.stage)
        assert list(last.arms) == ["right", "left"]  # every arm, in robot order
        assert last.ee == last.arms["right"].ee and last.gripper == last.arms["right"].gripper
        assert last.arms["right"].ee.p[1] < 0 < last.arms["left"].ee.p[1]
        assert last.arms["left"].gripper < 0.5 and not last.arms["left"].cutoff  # holding its handle
        client.xadd(POOL.control("w2"), ControlMessage("end", slot, "s1").fields())
        service.step_once()
    finally:
        service.shutdown()  # closes the recorder: the demo is written

    for _, fields in client.xrange(POOL.state("s1")):
        msg = json.loads(fields[b"m"])
        if msg["type"] == "episode_end":
            ends.append(msg)
    assert ends and ends[0]["kept"] and ends[0]["success"]
    metrics = ends[0]["metrics"]
    assert metrics["robot1_path_length_m"] > 0.1 and metrics["robot0_path_length_m"] > 0.1  # per arm
    assert metrics["robot0_path_length_m"] == metrics["path_length_m"]
    assert np.isfinite(metrics["duration_s"])  # session-level metrics as for one arm

    path = tmp_path / f"{task.name}-test.hdf5"
    with h5py.File(path, "r") as f:
        g = f["data/demo_0"]
        n = int(g.attrs["num_samples"])
        assert g["actions"].shape == (n, 14)
        obs_keys = set(g["obs"].keys())
        assert {f"robot{r}_{k}" for r in (0, 1) for k in ("eef_pos", "eef_quat", "joint_pos")} <= obs_keys
        assert g["obs/robot1_eef_pos"].shape == (n, 3)
    ((_name, ep),) = list(read_demos(path, with_model=True))
    replayer = Replayer(task.name, model=ep.model)
    try:
        assert replayer.divergence(ep.states, ep.actions) == 0.0  # replay exact
    finally:
        replayer.close()

    from cobalt.data import _export_names

    names, _ = _export_names([path])
    info = export_lerobot([str(path)], tmp_path / "lerobot", names=names, progress=False)
    action_names = info["features"]["action"]["names"]
    assert action_names[:7] == [f"robot0_{d}" for d in ("dx", "dy", "dz", "drx", "dry", "drz", "gripper")]
    assert action_names[7:] == [f"robot1_{d}" for d in ("dx", "dy", "dz", "drx", "dry", "drz", "gripper")]
    state_names = info["features"]["observation.state"]["names"]
    assert "robot1_eef_pos.x" in state_names and "robot0_joint_pos.j7" in state_names

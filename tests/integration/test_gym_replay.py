"""The gymnasium env is the worker's physics: a demo recorded through the real gateway and worker,
stepped in `cobalt/Lift-v0` from its first state with its recorded actions, gives its states back."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import h5py
import numpy as np

from tests.conftest import RedisServer
from tests.integration.conftest import Client, make_platform
from worker.gym_env import make_from_env_args


async def drive_grasp(c: Client, steps: int = 40) -> dict:
    """Pose mode: down towards the cube, close the gripper, lift; then end the episode."""
    for k in range(steps):
        s = min(k, steps // 2) / (steps // 2)
        lift = max(0, k - steps // 2) / (steps // 2)
        await c.pose([0.05 * s, 0.0, -0.2 * s + 0.1 * lift])
        if k == steps // 2 + 2:
            await c.send({"type": "gripper", "closed": True})
        await asyncio.sleep(0.05)
    await c.state_after(c.seq)
    await c.send({"type": "end"})
    return await c.expect("episode_end", timeout=15)


async def test_recorded_actions_reproduce_recorded_states_in_the_gym_env(
    redis_server: RedisServer, tmp_path: Path
) -> None:
    plat = make_platform(redis_server, COBALT_DATA_DIR=str(tmp_path), COBALT_RUN="gym")
    try:
        plat.start_basic(1)
        c = await Client.joined(plat.ws_url)
        end = await drive_grasp(c)
        assert end["reason"] == "end"
        await c.close()
    finally:
        plat.stop()

    with h5py.File(tmp_path / "lift-gym.hdf5", "r") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        g = f["data/demo_0"]
        states, acts = g["states"][()], g["actions"][()]
        obs = {k: g["obs"][k][()] for k in g["obs"]}
        rewards = g["rewards"][()]
    assert len(acts) >= 40 and np.abs(acts).max() > 0.5  # it moved

    env = make_from_env_args(env_args, terminate_on_success=False, max_episode_steps=len(acts) + 1)
    try:
        first, _ = env.reset(options={"state": states[0]})  # gymnasium's way to say reset_to
        for k in first:
            np.testing.assert_array_equal(first[k], obs[k][0])
        worst_state = worst_obs = 0.0
        for t in range(len(acts) - 1):
            o, r, _, _, _ = env.step(acts[t])
            worst_state = max(worst_state, float(np.abs(env.unwrapped.get_state() - states[t + 1]).max()))
            worst_obs = max(worst_obs, max(float(np.abs(o[k] - obs[k][t + 1]).max()) for k in o))
            assert r == rewards[t]
        assert worst_state <= 1e-6, worst_state
        assert worst_obs <= 1e-6, worst_obs
        # and the cube moved: the fingers touched it or the arm passed it (a non-trivial replay)
        assert np.abs(states[-1] - states[0]).max() > 0.05
    finally:
        env.close()

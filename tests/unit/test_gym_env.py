"""The gymnasium envs: API conformance, the task's reset distribution, action semantics, vector = single."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from worker import gym_env
from worker.engine import VectorEnv
from worker.tasks import TASKS, get_task


@pytest.fixture
def env():
    e = gymnasium.make("cobalt/Lift-v0", render_mode="rgb_array")
    yield e
    e.close()


def test_every_task_is_registered_under_cobalt_ids() -> None:
    assert gym_env.register_all() == [gym_env.env_id(t) for t in sorted(TASKS)]
    assert (
        gym_env.env_id("lift") == "cobalt/Lift-v0" and gym_env.env_id("pick_place") == "cobalt/PickPlace-v0"
    )
    assert "cobalt/Lift-v0" in gymnasium.registry


def test_lift_passes_gymnasiums_env_checker(env) -> None:
    check_env(env.unwrapped)  # raises on any API violation (spaces, seeding, determinism, render)


def test_reset_draws_the_workers_reset_distribution(env) -> None:
    engine = VectorEnv(get_task("lift"), 1, threads=1)
    starts = []
    for seed in (0, 1, 2):
        env.reset(seed=seed)
        engine.reset(0, seed=seed)  # the worker's reset with the same seed
        np.testing.assert_array_equal(env.unwrapped.get_state(), engine.get_state(0))
        starts.append(env.unwrapped.get_state())
    assert not np.allclose(starts[0], starts[1])  # the seed matters
    env.reset(seed=1)
    np.testing.assert_array_equal(env.unwrapped.get_state(), starts[1])  # and repeats
    engine.close()


def test_an_action_moves_the_target_by_its_fraction_of_the_speed_limit(env) -> None:
    obs, _ = env.reset(seed=0)
    task, slots = get_task("lift"), env.unwrapped.slots
    start = slots.target_pos[0].copy()
    env.step(np.array([1.0, 0, 0, 0, 0, 0, -1.0]))
    np.testing.assert_allclose(slots.target_pos[0] - start, [task.max_lin_speed * task.dt, 0, 0], atol=1e-12)
    for _ in range(30):  # the target runs ahead, the TCP follows it
        obs, *_ = env.step(np.array([0.0, 0, -1.0, 0, 0, 0, -1.0]))
    assert obs["robot0_eef_pos"][2] < start[2] - 0.15
    assert slots.target_pos[0][2] >= task.workspace_min[2]  # clamped to the task's workspace box
    for _ in range(10):
        obs, *_ = env.step(np.array([0.0, 0, 0, 0, 0, 0, 1.0]))  # +1 closes the gripper
    assert obs["robot0_gripper_qpos"].sum() < 0.05  # from 0.08 open: closed (on the cube, 5 cm wide)


def test_reset_to_a_state_and_get_state_round_trip(env) -> None:
    env.reset(seed=3)
    for _ in range(5):
        env.step(env.action_space.sample())
    state = env.unwrapped.get_state()
    obs_then = env.unwrapped.engine.observation(0)
    env.reset(seed=4)
    obs, _ = env.unwrapped.reset_to(state)
    np.testing.assert_array_equal(env.unwrapped.get_state(), state)
    for k in obs:
        np.testing.assert_array_equal(obs[k], obs_then[k])
    with pytest.raises(ValueError, match="shape"):
        env.unwrapped.reset_to(state[:-1])


def test_render_uses_the_tasks_cameras(env) -> None:
    env.reset(seed=0)
    front = env.render()
    assert front.shape == (128, 128, 3) and front.dtype == np.uint8 and front.std() > 5
    wrist = env.unwrapped.render_camera("wrist", 64, 96)
    assert wrist.shape == (64, 96, 3) and wrist.std() > 1
    with pytest.raises(ValueError, match="camera"):
        env.unwrapped.render_camera("nope")


def test_recorded_timestep_is_honoured_and_bad_ones_are_refused() -> None:
    e = gymnasium.make("cobalt/Lift-v0", timestep=0.005, substeps=10)
    assert e.unwrapped.model.opt.timestep == 0.005 and e.unwrapped.task.substeps == 10
    e.close()
    with pytest.raises(ValueError, match="substeps"):
        gymnasium.make("cobalt/Lift-v0", timestep=0.005, substeps=25)
    with pytest.raises(KeyError, match="unknown task"):
        gym_env.CobaltEnv(task="nope")


def test_vector_env_equals_single_envs_and_autoresets() -> None:
    n, steps = 3, 25
    vec = gymnasium.make_vec("cobalt/Lift-v0", num_envs=n, vectorization_mode="vector_entry_point")
    singles = [gymnasium.make("cobalt/Lift-v0") for _ in range(n)]
    rng = np.random.default_rng(0)
    vec.reset(seed=10)
    for i, s in enumerate(singles):
        s.reset(seed=10 + i)
    for _ in range(steps):
        a = rng.uniform(-1, 1, (n, 7))
        obs, rew, *_ = vec.step(a)
        for i, s in enumerate(singles):
            o, r, *_ = s.step(a[i])
            np.testing.assert_array_equal(vec.unwrapped.get_states()[i], s.unwrapped.get_state())
            np.testing.assert_array_equal(obs["object"][i], o["object"])
            assert rew[i] == r
    short = gym_env.CobaltVectorEnv("lift", 2, max_episode_steps=3)
    short.reset(seed=0)
    steps = [short.step(np.full((2, 7), 0.5)) for _ in range(4)]
    assert [s[3].tolist() for s in steps] == [[False, False], [False, False], [True, True], [False, False]]
    assert np.abs(steps[2][0]["robot0_joint_vel"]).max() > 0.01  # moving when the time ran out
    np.testing.assert_array_equal(steps[3][0]["robot0_joint_vel"], 0.0)  # the next step restarted it
    assert steps[3][1].tolist() == [0.0, 0.0]
    for e in (vec, short, *singles):
        e.close()

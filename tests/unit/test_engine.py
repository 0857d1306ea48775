"""VectorEnv on the Lift task: model, slot independence, reset, IK tracking, a scripted pick, replay."""

from __future__ import annotations

from collections.abc import Iterator

import mujoco
import numpy as np
import pytest

from protocol import quat
from worker import scene
from worker.engine import VectorEnv
from worker.tasks import TASKS, get_task

N = 3


@pytest.fixture(scope="module")
def env() -> Iterator[VectorEnv]:
    e = VectorEnv(get_task("lift"), N, threads=2)
    yield e
    e.close()


@pytest.fixture(autouse=True)
def fresh(env: VectorEnv) -> None:
    for slot in range(N):
        env.reset(slot, seed=slot)


def hold_targets(env: VectorEnv) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    poses = [env.ee_pose(s) for s in range(N)]
    return np.array([p for p, _ in poses]), np.array([q for _, q in poses]), np.zeros(N)


def only(slot: int) -> np.ndarray:
    active = np.zeros(N, dtype=bool)
    active[slot] = True
    return active


# ---------------------------------------------------------------- registry and model


def test_registry() -> None:
    assert "lift" in TASKS
    with pytest.raises(KeyError, match=r"known tasks: .*lift"):
        get_task("stack-everything")


def test_model_layout(env: VectorEnv) -> None:
    m = env.model
    assert m.nu == 9 and m.nq == 16  # 7 arm + 2 fingers + cube free joint
    assert m.opt.timestep == pytest.approx(0.002) and env.task.substeps == 25
    for cam in ("front", "top", "wrist"):
        assert m.camera(cam).id >= 0
    assert m.narena < 20 * 2**20  # per-MjData arena: no huge njmax/nconmax
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_WARMSTART  # exact replay


def test_home_pose_is_above_table_pointing_down(env: VectorEnv) -> None:
    pos, q = env.ee_pose(0)
    assert pos[2] > scene.TABLE_TOP_Z + 0.15
    assert quat.angle_between(q, np.array(scene.HOME_TCP_QUAT)) < np.radians(1)
    assert env.gripper_opening(0) == pytest.approx(1.0)
    assert not env.success(0)


def test_model_xml_reloads(env: VectorEnv) -> None:
    m2 = mujoco.MjModel.from_xml_string(env.model_xml())
    assert (m2.nq, m2.nu, m2.nmesh) == (env.model.nq, env.model.nu, env.model.nmesh)


def test_observation_keys(env: VectorEnv) -> None:
    obs = env.observation(0)
    shapes = {k: v.shape for k, v in obs.items()}
    assert shapes["robot0_eef_pos"] == (3,) and shapes["robot0_eef_quat"] == (4,)
    assert shapes["robot0_gripper_qpos"] == (2,) and shapes["robot0_joint_pos"] == (7,)
    assert shapes["object"] == (7,)
    assert obs["object"][2] == pytest.approx(scene.CUBE_POS[2], abs=1e-3)


# ---------------------------------------------------------------- slots and reset


def test_slots_are_independent(env: VectorEnv) -> None:
    pos, q, g = hold_targets(env)
    before = [env.get_state(s) for s in range(N)]
    pos[0] += [0.05, 0.0, -0.05]
    pos[1] += [0.0, 0.05, 0.0]  # commanded but inactive: must not move
    for _ in range(10):
        env.step(pos, q, g, only(0))
    assert np.linalg.norm(env.ee_pose(0)[0] - pos[0]) < 0.01
    for s in (1, 2):
        assert np.array_equal(env.get_state(s), before[s])


def test_reset_restores_and_randomises(env: VectorEnv) -> None:
    start = env.get_state(0)
    pos, q, g = hold_targets(env)
    pos[0] += [0.05, 0.05, 0.0]
    for _ in range(5):
        env.step(pos, q, g, only(0))
    env.reset(0, seed=0)
    assert np.array_equal(env.get_state(0), start)
    cube = [env.observation(s)["object"][:2] for s in range(N)]
    assert not np.allclose(cube[0], cube[1])  # different seeds, different cube positions
    assert np.all(np.abs(np.array(cube) - scene.CUBE_POS[:2]) <= 0.03 + 1e-9)


# ---------------------------------------------------------------- control quality


def test_ik_tracks_a_moving_target(env: VectorEnv) -> None:
    pos, q, g = hold_targets(env)
    start, q0 = pos[0].copy(), q[0].copy()
    for k in range(1, 21):  # 10 cm in x over 1 s (20 ticks)
        pos[0] = start + np.array([0.1 * k / 20, 0, 0])
        env.step(pos, q, g, only(0))
    for _ in range(10):  # settle for 0.5 s
        env.step(pos, q, g, only(0))
    ee, ee_q = env.ee_pose(0)
    assert np.linalg.norm(ee - pos[0]) < 0.01
    assert quat.angle_between(ee_q, q0) < np.radians(3)


def test_ik_tracks_orientation(env: VectorEnv) -> None:
    pos, q, g = hold_targets(env)
    q0 = q[0].copy()
    for k in range(1, 11):  # 0.5 rad about world z over 0.5 s
        q[0] = quat.mul(quat.from_rotvec([0, 0, 0.05 * k]), q0)
        env.step(pos, q, g, only(0))
    for _ in range(10):
        env.step(pos, q, g, only(0))
    ee, ee_q = env.ee_pose(0)
    assert quat.angle_between(ee_q, q[0]) < np.radians(3)
    assert np.linalg.norm(ee - pos[0]) < 0.01


def scripted_pick(env: VectorEnv, slot: int) -> None:
    """Move above the cube (turned to its yaw), descend, close, lift: 0.5 s per phase."""
    pos, q, g = hold_targets(env)
    cube = env.observation(slot)["object"]
    yaw = 2 * np.arctan2(cube[5], cube[6])  # `object` quaternions are xyzw (robosuite)
    yaw = (yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4  # a cube face is never more than 45° away
    q[slot] = quat.mul(quat.from_rotvec([0, 0, yaw]), q[slot])
    start = pos[slot].copy()
    above, grasp = cube[:3] + np.array([0, 0, 0.12]), cube[:3] + np.array([0, 0, 0.015])
    lift = grasp + np.array([0, 0, 0.15])

    def move(a: np.ndarray, b: np.ndarray, closed: float, ticks: int, hold: int = 10) -> None:
        g[slot] = closed
        for k in range(1, ticks + hold + 1):
            pos[slot] = a + (b - a) * min(k / ticks, 1.0)
            env.step(pos, q, g, only(slot))

    move(start, above, 0.0, 20)
    move(above, grasp, 0.0, 15)
    move(grasp, grasp, 1.0, 1, hold=19)
    assert env.gripper_opening(slot) < 0.8  # fingers stopped by the cube, not fully closed
    move(grasp, lift, 1.0, 20)


def test_scripted_pick_lifts_the_cube(env: VectorEnv) -> None:
    scripted_pick(env, 1)
    assert env.success(1)
    assert env.observation(1)["object"][2] > scene.CUBE_POS[2] + 0.1
    assert not env.success(0)


# ---------------------------------------------------------------- replay


def test_get_set_state_replays_exactly(env: VectorEnv) -> None:
    pos, q, g = hold_targets(env)
    active = np.ones(N, dtype=bool)
    pos[0] += [0.03, -0.02, -0.1]
    g[0] = 1.0
    for _ in range(5):  # moving, with contacts: velocities are non-zero
        env.step(pos, q, g, active)
    state = env.get_state(0)
    assert state.shape == (1 + env.model.nq + env.model.nv,)  # [time, qpos, qvel] as robomimic stores
    env.step(pos, q, g, only(0))
    expected = env.get_state(0)
    # Replay the same state in every slot (different histories) and step them together on threads.
    for s in range(N):
        env.set_state(s, state)
    pos[:] = pos[0]
    q[:] = q[0]
    g[:] = g[0]
    env.step(pos, q, g, active)
    for s in range(N):
        assert np.array_equal(env.get_state(s), expected)


# ---------------------------------------------------------------- batched paths


def wander(env: VectorEnv, ticks: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Different targets per slot, a few ticks in: slots in distinct, moving states."""
    pos, q, g = hold_targets(env)
    pos += np.array([[0.04, -0.02, -0.06], [-0.03, 0.05, 0.02], [0.0, 0.0, -0.08]])[:N]
    q[1] = quat.mul(quat.from_rotvec([0.0, 0.2, 0.1]), q[1])
    g[2] = 1.0
    for _ in range(ticks):
        env.step(pos, q, g, np.ones(N, dtype=bool))
    return pos, q, g


def test_batch_ik_equals_one_reference_iteration(env: VectorEnv) -> None:
    pos, q, _ = wander(env)
    pos += 0.02
    slots = np.arange(N)
    batch = env.solve_ik_batch(slots, pos, q)
    iters, env.ik_iters = env.ik_iters, 1
    try:
        ref = np.array([env.solve_ik(s, pos[s], q[s]) for s in slots])
    finally:
        env.ik_iters = iters
    assert np.allclose(batch, ref, rtol=0, atol=1e-9)


def test_a_slot_steps_the_same_alone_or_in_any_batch(env: VectorEnv) -> None:
    """Row-wise IK: the next state depends on the slot's own state and target only (exact replay)."""
    pos, q, g = wander(env)
    state = env.get_state(1)
    env.step(pos, q, g, only(1))
    alone = env.get_state(1)
    for s in range(N):
        env.set_state(s, state)
    pos[:], q[:], g[:] = pos[1], q[1], g[1]
    env.step(pos, q, g, np.ones(N, dtype=bool))  # slot 1 is now the middle row of three
    for s in range(N):
        assert np.array_equal(env.get_state(s), alone)


def test_batch_reads_equal_per_slot_reads(env: VectorEnv) -> None:
    wander(env)
    slots = [2, 0, 1]
    pos, q = env.ee_poses(slots)
    for j, s in enumerate(slots):
        p1, q1 = env.ee_pose(s)
        assert np.array_equal(pos[j], p1) and np.array_equal(q[j], q1)  # bit-identical
    openings = [env.gripper_opening(s) for s in slots]
    assert np.allclose(env.gripper_openings(slots), openings, rtol=0, atol=1e-15)
    assert list(env.successes(slots)) == [env.success(s) for s in slots]
    assert np.array_equal(env.states(slots), np.array([env.get_state(s) for s in slots]))
    for s, obs in zip(slots, env.observations(slots), strict=True):
        ref = env.observation(s)
        assert obs.keys() == ref.keys()
        assert all(np.array_equal(obs[k], ref[k]) for k in ref)


def test_per_slot_reference_ik_still_tracks() -> None:
    with VectorEnv(get_task("lift"), 1, threads=1, ik="per_slot") as ref:
        pos, q = ref.ee_pose(0)
        goal = pos + np.array([0.05, 0.0, -0.05])
        for _ in range(15):
            ref.step(goal[None], q[None], np.zeros(1), np.ones(1, dtype=bool))
        assert np.linalg.norm(ref.ee_pose(0)[0] - goal) < 0.01


def test_stepped_readings_equal_fresh_reads_and_follow_resets(env: VectorEnv) -> None:
    """What the tick reports (read in the stepping threads) is what reading the slots now gives,
    success included, and a slot reset since its step is read anew rather than from the step."""
    from worker.tasks.common import set_free_pose

    pos, q, g = wander(env)
    d = env.data[1]  # the cube 20 cm up: still above the lift height after one tick of falling
    set_free_pose(env.model, d, "cube_joint", d.xpos[env.object_bodies[0]] + [0.0, 0.0, 0.2])
    env.step(pos, q, g, np.ones(N, dtype=bool))
    slots = np.array([2, 0, 1])
    ok, p, qq, grip = env.stepped(slots)
    ref_p, ref_q = env.ee_poses(slots)
    assert list(ok) == list(env.successes(slots)) == [False, False, True]
    assert np.array_equal(p, ref_p) and np.array_equal(qq, ref_q)  # bit-identical
    assert np.array_equal(grip, env.gripper_openings(slots)) and grip[0] < grip[1]  # slot 2 closes
    env.reset(1, seed=3)
    ok, p, qq, grip = env.stepped(slots)
    assert list(ok) == [False, False, False]
    assert grip[2] == env.gripper_opening(1)
    assert np.array_equal(p[2], env.ee_pose(1)[0]) and np.array_equal(qq[2], env.ee_pose(1)[1])

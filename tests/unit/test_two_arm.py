"""Two-arm tasks: per-arm control (each arm its own target, workspace clamp and safety cut-off),
robomimic's two-arm observation names, and the concatenated action (robot0 then robot1)."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from protocol.messages import Pose, SessionCommand
from worker.actions import RAW_ACTION_DIM
from worker.control import BatchController
from worker.engine import VectorEnv
from worker.gym_env import CobaltEnv
from worker.tasks import get_task
from worker.tasks.two_arm import OVERLAP


@pytest.fixture(scope="module")
def lift_env():
    env = VectorEnv(get_task("two_arm_lift"), 2, threads=1)
    yield env
    env.close()


def pose_cmd(p, seq=1, q=(0.0, 1.0, 0.0, 0.0)) -> SessionCommand:
    return SessionCommand(seq, 0.0, 0.0, "pose", Pose(p=list(p), q=list(q)), engaged=True)


def test_task_info_lists_both_arms_in_robot_order_with_their_workspaces() -> None:
    for name in ("two_arm_lift", "two_arm_transport"):
        info = get_task(name).info()
        assert info["arms"] == ["right", "left"]
        ws = info["arm_workspaces"]
        assert ws["right"]["max"][1] == OVERLAP and ws["left"]["min"][1] == -OVERLAP
        assert info["workspace"] == ws["right"]  # the top-level box is the first arm's


def test_observations_use_robomimic_two_arm_names(lift_env: VectorEnv) -> None:
    obs = lift_env.observation(0)
    for r in ("robot0", "robot1"):
        assert obs[f"{r}_eef_pos"].shape == (3,) and obs[f"{r}_joint_pos"].shape == (7,)
    assert obs["robot0_eef_pos"][1] < 0 < obs["robot1_eef_pos"][1]  # right arm at -y, left at +y
    batch = lift_env.observations([0, 1])
    for key, value in obs.items():
        np.testing.assert_array_equal(batch[0][key], value)


def test_each_arm_follows_only_its_own_target(lift_env: VectorEnv) -> None:
    env = lift_env
    env.reset(0, seed=0)
    env.reset(1, seed=0)
    pos, quat = env.ee_poses_rows([0, 1])  # rows: slot0 right, slot0 left, slot1 right, slot1 left
    target = pos.copy()
    target[1] += [0.0, -0.08, -0.05]  # slot 0's left arm only
    for _ in range(20):
        env.step(target, quat, np.zeros(4), np.array([True, True]))
    now, _ = env.ee_poses_rows([0, 1])
    assert np.linalg.norm(now[1] - target[1]) < 0.02  # the left arm got there
    assert np.linalg.norm(now[0] - pos[0]) < 0.005  # the right arm of the same slot held still
    assert np.linalg.norm(now[2:] - pos[2:], axis=1).max() < 0.005  # slot 1 held both arms still


def test_workspace_clamp_and_cut_off_are_per_arm() -> None:
    task = get_task("two_arm_lift")
    ctl = BatchController(task, 1, task.dt, arms=2)
    home_r, home_l = np.array([0.0, -0.3, 1.0]), np.array([0.0, 0.3, 1.0])
    q = np.array([0.0, 1.0, 0.0, 0.0])
    ctl.reset(0, home_r, q)
    ctl.reset(1, home_l, q)
    active = np.ones(2, dtype=bool)
    ctl.update([pose_cmd([0, 0, 0]), pose_cmd([0, 0, 0])], active, 0.0)  # engage both at the origin
    # Both arms are sent to world y = -0.2: inside the right arm's box, past the left arm's.
    for k in range(1, 60):
        f = min(1.0, k / 40)
        pos, _, _ = ctl.update(
            [pose_cmd([0.0, 0.1 * f, 0.0], k + 1), pose_cmd([0.0, -0.5 * f, 0.0], k + 1)], active, k * 50.0
        )
    assert pos[0, 1] == pytest.approx(-0.2) and not ctl.clamped[0]
    assert pos[1, 1] == pytest.approx(-OVERLAP) and ctl.clamped[1]
    # A dropped phone on the left: a 0.5 m jump in one tick cuts off the left arm only.
    held_left = pos[1].copy()
    pos, _, _ = ctl.update([pose_cmd([0.0, 0.1, -0.01], 70), pose_cmd([0.0, -0.5, -0.5], 70)], active, 3500.0)
    assert ctl.cutoff.tolist() == [False, True]
    np.testing.assert_array_equal(pos[1], held_left)
    assert pos[0, 2] == pytest.approx(0.99)  # the right arm keeps following its device


def test_the_gym_env_takes_both_arms_actions_robot0_first() -> None:
    env = CobaltEnv("two_arm_lift")
    try:
        assert env.action_space.shape == (14,)
        env.reset(seed=0)
        before = env.slots.target_pos.copy()
        action = np.zeros(14)
        action[7 + 2] = 1.0  # robot1 (left) dz = +1: one per-tick speed limit up
        env.step(action)
        step = env.slots.target_pos - before
        assert step[0] == pytest.approx([0, 0, 0]) and step[1] == pytest.approx([0, 0, env.slots.max_step])
    finally:
        env.close()


def test_the_tick_core_keeps_seq_control_and_state_per_arm() -> None:
    from protocol.messages import State
    from protocol.streams import ControlMessage
    from worker.tick import ResetSlot, TickCore

    task = get_task("two_arm_lift")
    core = TickCore(task, 2, "w", recording=True, arms=task.arms)
    assert core.command_keys("s") == [(0, ""), (1, "left")]
    home = np.array([[0.0, -0.3, 1.0], [0.0, 0.3, 1.0]])
    quat = np.tile([0.0, 1.0, 0.0, 0.0], (2, 1))
    msg = ControlMessage.from_fields({b"op": b"attach", b"slot": b"1", b"session": b"s"})
    assert msg is not None
    for effect in core.control(msg):
        if isinstance(effect, ResetSlot):
            core.reseeded(effect.slot, home, quat)
    # Tick 1: both arms engage at the device origin. Tick 2: only the left arm's device moves down;
    # the right arm's command is stale (an older seq) and must not count.
    core.plan([(1, "s", pose_cmd([0, 0, 0], 5), 0), (1, "s", pose_cmd([0, 0, 0], 5), 1)], 0.0)
    plan = core.plan([(1, "s", pose_cmd([0, 0, 0.1], 4), 0), (1, "s", pose_cmd([0, 0, -0.02], 6), 1)], 50.0)
    assert plan is not None and plan.actions.shape == (1, 14)
    assert np.all(plan.actions[0, :6] == 0.0)  # robot0 (right): no motion
    assert plan.actions[0, 7 + 2] < 0  # robot1 (left): down
    rows = plan.pos.reshape(2, 2, 3)[1]  # slot 1's two arm rows
    assert rows[0] == pytest.approx(home[0]) and rows[1] == pytest.approx(home[1] + [0, 0, -0.02])
    out = core.after_step(
        plan,
        60.0,
        np.array([False]),
        rows,
        quat,
        np.array([1.0, 0.5]),
        stages=np.array([0]),
        objects=np.zeros((1, 7)),
    )
    assert out.records is not None and out.records.arm_commands is not None
    assert out.records.target["pos"].shape == (1, 6) and out.records.target["gripper"].shape == (1, 2)
    assert [c.seq for c in out.records.arm_commands[0] if c is not None] == [5, 6]  # every arm's command
    assert out.records.raw.shape == (1, 2 * RAW_ACTION_DIM)  # every arm's raw command, robot order
    right, left = out.records.raw[0, :3], out.records.raw[0, RAW_ACTION_DIM : RAW_ACTION_DIM + 3]
    assert right.tolist() == [0, 0, 0] and left.tolist() == [0, 0, -0.02]
    session, slot, raw = out.states[0]
    state = msgspec.json.decode(raw, type=State)
    assert (session, slot, state.seq) == ("s", 1, 5)  # top-level seq: the first arm's command
    assert list(state.arms) == ["right", "left"] and state.arms["left"].gripper == 0.5
    assert state.arms["left"].ee.p == pytest.approx(list(home[1] + [0, 0, -0.02]))


def test_the_two_arm_gym_ids_and_the_vector_env() -> None:
    import gymnasium

    from worker.gym_env import make_vector

    env = gymnasium.make("worker.gym_env:cobalt/TwoArmLift-v0")
    try:
        obs, _ = env.reset(seed=1)
        assert env.action_space.shape == (14,) and "robot1_eef_pos" in obs
    finally:
        env.close()
    venv = make_vector("two_arm_transport", num_envs=2)
    try:
        obs, _ = venv.reset(seed=0)
        assert venv.single_action_space.shape == (14,) and obs["robot1_eef_pos"].shape == (2, 3)
        obs, reward, *_ = venv.step(np.zeros((2, 14)))
        assert reward.shape == (2,)
    finally:
        venv.close()


def test_a_two_arm_task_never_gets_the_one_arm_warp_engine() -> None:
    from worker.engine import make_engine
    from worker.warp_engine import unsupported_reason

    task = get_task("two_arm_lift")
    assert "multi-arm" in unsupported_reason(task.build_model())  # the probe then picks MuJoCo
    with pytest.raises(ValueError, match="2 arms"):
        make_engine("warp", task, 1)


def test_an_episode_where_only_the_left_arm_moved_is_kept() -> None:
    from dataset.keep import commanded_motion, step_moves

    still = np.zeros(14)
    still[6] = still[13] = -1.0  # both grippers open
    left_moves = still.copy()
    left_moves[7] = 0.5  # robot1 dx
    left_closes = still.copy()
    left_closes[13] = 1.0
    assert not step_moves(still, np.array([-1.0, -1.0]))
    assert step_moves(left_moves, np.array([-1.0, -1.0])) and step_moves(left_closes, np.array([-1.0, -1.0]))
    assert not commanded_motion(np.stack([still, still]))
    assert commanded_motion(np.stack([still, left_closes]))
    # one arm: unchanged
    assert not step_moves(still[:7], -1.0) and step_moves(left_moves[7:], -1.0)

"""SlotController: clutched absolute pose mode, twist mode with dead-man, workspace and speed clamps."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from protocol import quat
from protocol.messages import Pose, SessionCommand, Twist
from tests.unit.slot_controller import SlotController
from worker.control import DEADMAN_MS, BatchController, ControlLimits

DT = 0.05
LIMITS = ControlLimits(
    workspace_min=(-1.0, -1.0, 0.0), workspace_max=(1.0, 1.0, 2.0), max_lin_speed=1.0, max_ang_speed=2.0
)
E0 = np.array([0.1, 0.2, 0.9])
QE0 = np.array([0.0, 1.0, 0.0, 0.0])  # TCP pointing down
SMALL_STEP = 0.02  # below max_lin_speed * DT = 0.05


def rotz(angle: float) -> np.ndarray:
    return np.array([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)])


def pose_cmd(p, q=(1.0, 0.0, 0.0, 0.0), engaged=True, seq=0, t=0.0, gripper=False) -> SessionCommand:
    return SessionCommand(
        seq=seq,
        t_sent=t,
        t_recv=t,
        mode="pose",
        pose=Pose(p=list(p), q=list(q)),
        engaged=engaged,
        gripper_closed=gripper,
    )


def twist_cmd(v=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0), t_recv=0.0, seq=0) -> SessionCommand:
    return SessionCommand(
        seq=seq, t_sent=t_recv, t_recv=t_recv, mode="twist", twist=Twist(v=list(v), w=list(w))
    )


@pytest.fixture
def ctl() -> SlotController:
    c = SlotController(LIMITS, DT)
    c.reset(E0, QE0)
    return c


@pytest.fixture
def uncut() -> SlotController:
    """Velocity cut-off off: for tests of the clamps that jump the device on purpose."""
    c = SlotController(LIMITS, DT, cutoff_factor=None)
    c.reset(E0, QE0)
    return c


def assert_quat_close(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> None:
    assert quat.angle_between(a, b) < 1e-6 or np.allclose(a, b, atol=tol)


# ---------------------------------------------------------------- quaternion helpers vs MuJoCo


def test_quat_helpers_match_mujoco() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        a, b = quat.normalize(rng.normal(size=4)), quat.normalize(rng.normal(size=4))
        ref = np.zeros(4)
        mujoco.mju_mulQuat(ref, a, b)
        assert np.allclose(quat.mul(a, b), ref)
        mujoco.mju_negQuat(ref, a)
        assert np.allclose(quat.conj(a), ref)
        vel = np.zeros(3)
        canon = a if a[0] >= 0 else -a
        mujoco.mju_quat2Vel(vel, canon, 1.0)
        assert np.allclose(quat.to_rotvec(a), vel)
        assert np.allclose(quat.from_rotvec(quat.to_rotvec(canon)), canon)


def test_yaw_helpers_match_mujoco() -> None:
    """The heading the experts and the loadtest's operators aim with: the x axis's angle about world z
    (MuJoCo's rotation matrix), a turn about z (MuJoCo's product), and the square grasp's turn."""
    rng = np.random.default_rng(2)
    for _ in range(20):
        q, yaw = quat.normalize(rng.normal(size=4)), float(rng.uniform(-math.pi, math.pi))
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, q)
        assert math.isclose(quat.yaw(q), math.atan2(mat[3], mat[0]), abs_tol=1e-12)
        ref, axis = np.zeros(4), np.zeros(4)
        mujoco.mju_axisAngle2Quat(axis, np.array([0.0, 0.0, 1.0]), yaw)
        mujoco.mju_mulQuat(ref, axis, q)
        assert np.allclose(quat.turn_z(yaw, q), ref)
        square = quat.square_yaw(yaw)
        assert -math.pi / 4 <= square < math.pi / 4
        assert math.isclose(math.remainder(yaw - square, math.pi / 2), 0.0, abs_tol=1e-12)


def test_rotvec_of_identity_and_half_turn() -> None:
    assert np.allclose(quat.to_rotvec(quat.IDENTITY), 0)
    assert np.allclose(quat.to_rotvec(-quat.IDENTITY), 0)  # the double cover: -I is no rotation
    assert np.isclose(np.linalg.norm(quat.to_rotvec(rotz(math.pi))), math.pi)


# ---------------------------------------------------------------- hold


def test_no_command_holds(ctl: SlotController) -> None:
    for k in range(5):
        out = ctl.update(None, now_ms=k * 50.0)
        assert np.allclose(out.target_pos, E0)
        assert_quat_close(out.target_quat, QE0)
        assert out.gripper == 0.0


def test_reset_clamps_into_workspace() -> None:
    c = SlotController(LIMITS, DT)
    c.reset(np.array([5.0, 0.0, -1.0]), QE0)
    assert np.allclose(c.update(None, 0.0).target_pos, [1.0, 0.0, 0.0])


def test_dt_defaults_to_task_rate() -> None:
    class Task:
        workspace_min = (0.0, 0.0, 0.0)
        workspace_max = (1.0, 1.0, 1.0)
        max_lin_speed = 1.0
        max_ang_speed = 1.0
        dt = 0.1

    assert SlotController(Task()).dt == 0.1


# ---------------------------------------------------------------- pose mode


def test_disengaged_pose_moves_nothing(ctl: SlotController) -> None:
    for k in range(5):
        out = ctl.update(pose_cmd([0.3 * k, 0, 0], engaged=False, seq=k), now_ms=0.0)
        assert np.allclose(out.target_pos, E0)
    assert not ctl.engaged


def test_engage_anchors_at_current_target(ctl: SlotController) -> None:
    # The device is far from the robot: engaging must not jump the target.
    out = ctl.update(pose_cmd([3.0, -2.0, 1.0], q=rotz(1.0)), now_ms=0.0)
    assert np.allclose(out.target_pos, E0)
    assert_quat_close(out.target_quat, QE0)
    assert ctl.engaged


def test_engaged_follows_device_delta(ctl: SlotController) -> None:
    ctl.update(pose_cmd([3.0, -2.0, 1.0]), 0.0)
    out = ctl.update(pose_cmd([3.0 + SMALL_STEP, -2.0, 1.0 - SMALL_STEP]), 50.0)
    assert np.allclose(out.target_pos, E0 + np.array([SMALL_STEP, 0, -SMALL_STEP]))


def test_engaged_rotation_is_world_frame_delta(ctl: SlotController) -> None:
    q0 = rotz(0.3)
    ctl.update(pose_cmd([0, 0, 0], q=q0), 0.0)
    out = ctl.update(pose_cmd([0, 0, 0], q=quat.mul(rotz(0.05), q0)), 50.0)
    expected = quat.mul(rotz(0.05), QE0)
    assert quat.angle_between(out.target_quat, expected) < 1e-9


def test_quaternion_sign_of_device_does_not_matter(ctl: SlotController) -> None:
    ctl.update(pose_cmd([0, 0, 0], q=rotz(0.3)), 0.0)
    out = ctl.update(pose_cmd([0, 0, 0], q=-rotz(0.35)), 50.0)
    assert quat.angle_between(out.target_quat, quat.mul(rotz(0.05), QE0)) < 1e-9
    assert out.target_quat[0] >= 0


def test_lost_message_does_not_drift(ctl: SlotController) -> None:
    """The target is a function of the latest device pose: skipping messages changes nothing."""
    other = SlotController(LIMITS, DT)
    other.reset(E0, QE0)
    path = [np.array([0.0, 0.01 * k, 0.0]) for k in range(10)]
    for k, p in enumerate(path):
        a = ctl.update(pose_cmd(p, seq=k), 50.0 * k)
        lost = k % 3 == 1  # `other` loses every third message
        b = other.update(None if lost else pose_cmd(p, seq=k), 50.0 * k)
    assert np.allclose(a.target_pos, b.target_pos)
    assert np.allclose(a.target_pos, E0 + path[-1])


def test_same_command_twice_is_idempotent(ctl: SlotController) -> None:
    ctl.update(pose_cmd([0, 0, 0]), 0.0)
    cmd = pose_cmd([SMALL_STEP, 0, 0], seq=1)
    first = ctl.update(cmd, 50.0)
    second = ctl.update(cmd, 100.0)
    assert np.allclose(first.target_pos, second.target_pos)


def test_disengage_holds_and_reengage_reanchors(ctl: SlotController) -> None:
    ctl.update(pose_cmd([0, 0, 0]), 0.0)
    held = ctl.update(pose_cmd([SMALL_STEP, 0, 0]), 50.0).target_pos
    # Clutch released: the operator re-centres the device; the target stays put.
    for k in range(5):
        out = ctl.update(pose_cmd([-0.5 + 0.1 * k, 0.3, 0], engaged=False), 100.0 + k)
        assert np.allclose(out.target_pos, held)
    # Re-engaged far away: no jump, then relative motion from the new anchor.
    assert np.allclose(ctl.update(pose_cmd([-0.7, 0.3, 0.1]), 200.0).target_pos, held)
    out = ctl.update(pose_cmd([-0.7, 0.3 + SMALL_STEP, 0.1]), 250.0)
    assert np.allclose(out.target_pos, held + np.array([0, SMALL_STEP, 0]))


def test_pose_mode_has_no_deadman(ctl: SlotController) -> None:
    ctl.update(pose_cmd([0, 0, 0], t=0.0), 0.0)
    out = ctl.update(pose_cmd([SMALL_STEP, 0, 0], t=0.0), now_ms=10_000.0)
    assert np.allclose(out.target_pos, E0 + np.array([SMALL_STEP, 0, 0]))


def test_gripper_follows_latest_command_and_holds(ctl: SlotController) -> None:
    assert ctl.update(pose_cmd([0, 0, 0], gripper=True), 0.0).gripper == 1.0
    assert ctl.update(None, 50.0).gripper == 1.0
    assert ctl.update(pose_cmd([0, 0, 0], engaged=False, gripper=False), 100.0).gripper == 0.0


# ---------------------------------------------------------------- twist mode


def test_twist_integrates_velocity(ctl: SlotController) -> None:
    for k in range(10):
        out = ctl.update(twist_cmd(v=(0.2, 0.0, -0.1), t_recv=50.0 * k), now_ms=50.0 * k + 10)
    assert np.allclose(out.target_pos, E0 + 10 * DT * np.array([0.2, 0.0, -0.1]))


def test_twist_integrates_angular_velocity_in_world_frame(ctl: SlotController) -> None:
    for k in range(10):
        out = ctl.update(twist_cmd(w=(0.0, 0.0, 1.0), t_recv=50.0 * k), now_ms=50.0 * k)
    assert quat.angle_between(out.target_quat, quat.mul(rotz(10 * DT), QE0)) < 1e-9
    assert np.allclose(out.target_pos, E0)


def test_twist_deadman_stops_stale_command(ctl: SlotController) -> None:
    cmd = twist_cmd(v=(0.2, 0, 0), t_recv=1000.0)
    moved = ctl.update(cmd, now_ms=1000.0 + DEADMAN_MS).target_pos  # exactly at the limit: still live
    assert np.allclose(moved, E0 + np.array([0.2 * DT, 0, 0]))
    for k in range(1, 6):  # the same latest command, re-read each tick, now too old
        out = ctl.update(cmd, now_ms=1000.0 + DEADMAN_MS + k)
        assert np.allclose(out.target_pos, moved)
    # A fresh command moves again.
    out = ctl.update(twist_cmd(v=(0.2, 0, 0), t_recv=2000.0), now_ms=2010.0)
    assert np.allclose(out.target_pos, moved + np.array([0.2 * DT, 0, 0]))


def test_twist_then_pose_reanchors(ctl: SlotController) -> None:
    ctl.update(pose_cmd([0, 0, 0]), 0.0)
    ctl.update(twist_cmd(v=(0.2, 0, 0), t_recv=50.0), 50.0)
    here = ctl.update(None, 100.0).target_pos
    # Still "engaged" in the pose message, but the mode switch forces a fresh anchor: no jump.
    assert np.allclose(ctl.update(pose_cmd([0.5, 0, 0]), 150.0).target_pos, here)


# ---------------------------------------------------------------- clamps


def test_workspace_clamp_in_pose_mode(uncut: SlotController) -> None:
    uncut.update(pose_cmd([0, 0, 0]), 0.0)
    for k in range(200):
        out = uncut.update(pose_cmd([0, 0, -5.0]), 50.0 * k)
    assert np.allclose(out.target_pos, [E0[0], E0[1], 0.0])
    # Absolute mapping: coming back starts moving away from the wall at once (no wound-up offset).
    out = uncut.update(pose_cmd([0, 0, -E0[2] + SMALL_STEP]), 1e4)
    assert np.allclose(out.target_pos, [E0[0], E0[1], SMALL_STEP])


def test_workspace_clamp_in_twist_mode(ctl: SlotController) -> None:
    for k in range(100):
        out = ctl.update(twist_cmd(v=(1.0, -1.0, 1.0), t_recv=50.0 * k), 50.0 * k)
    assert np.allclose(out.target_pos, [1.0, -1.0, 2.0])
    assert np.all(out.target_pos <= LIMITS.workspace_max) and np.all(out.target_pos >= LIMITS.workspace_min)


def test_linear_speed_clamp(uncut: SlotController) -> None:
    uncut.update(pose_cmd([0, 0, 0]), 0.0)
    prev = E0
    jump = np.array([0.3, 0.4, 0.0])  # 0.5 m at once; 1 m/s x 50 ms = 5 cm per tick
    for k in range(1, 10):
        out = uncut.update(pose_cmd(jump), 50.0 * k)
        assert np.linalg.norm(out.target_pos - prev) <= LIMITS.max_lin_speed * DT + 1e-12
        prev = out.target_pos
    assert np.allclose(prev, E0 + jump * 9 * 0.05 / 0.5)  # straight line towards the goal
    out = uncut.update(pose_cmd(jump), 500.0)
    assert np.allclose(out.target_pos, E0 + jump)  # arrives after 10 ticks, then holds
    assert np.allclose(uncut.update(pose_cmd(jump), 550.0).target_pos, E0 + jump)


def test_twist_speed_clamp(uncut: SlotController) -> None:
    out = uncut.update(twist_cmd(v=(5.0, 0, 0), t_recv=0.0), 0.0)
    assert np.allclose(out.target_pos, E0 + np.array([LIMITS.max_lin_speed * DT, 0, 0]))


def test_angular_speed_clamp(uncut: SlotController) -> None:
    uncut.update(pose_cmd([0, 0, 0]), 0.0)
    goal = quat.mul(rotz(1.0), QE0)  # 1 rad at once; 2 rad/s x 50 ms = 0.1 rad per tick
    prev = QE0
    for k in range(1, 10):
        out = uncut.update(pose_cmd([0, 0, 0], q=rotz(1.0)), 50.0 * k)
        assert quat.angle_between(prev, out.target_quat) <= LIMITS.max_ang_speed * DT + 1e-9
        prev = out.target_quat
    assert math.isclose(quat.angle_between(prev, goal), 0.1, abs_tol=1e-9)
    out = uncut.update(pose_cmd([0, 0, 0], q=rotz(1.0)), 500.0)
    assert quat.angle_between(out.target_quat, goal) < 1e-9


def test_output_is_a_copy(ctl: SlotController) -> None:
    out = ctl.update(None, 0.0)
    out.target_pos[:] = 99.0
    assert np.allclose(ctl.update(None, 50.0).target_pos, E0)


# ---------------------------------------------------------------- velocity cut-off


def test_pose_jump_cuts_off_until_the_clutch_is_released(ctl: SlotController) -> None:
    ctl.update(pose_cmd([0, 0, 0]), 0.0)
    held = ctl.update(pose_cmd([SMALL_STEP, 0, 0]), 50.0).target_pos
    out = ctl.update(pose_cmd([0.5, 0, 0], gripper=True), 100.0)  # dropped phone: 0.48 m in one tick
    assert out.cutoff and ctl.cutoff and not ctl.engaged
    assert np.allclose(out.target_pos, held) and out.gripper == 0.0
    for k in range(3):  # still engaged, device back near its old pose: stays off
        out = ctl.update(pose_cmd([SMALL_STEP, 0, 0]), 150.0 + 50 * k)
        assert out.cutoff and np.allclose(out.target_pos, held)
    assert not ctl.update(pose_cmd([0.5, 0, 0], engaged=False), 300.0).cutoff  # clutch released
    assert np.allclose(ctl.update(pose_cmd([0.5, 0, 0]), 350.0).target_pos, held)  # re-anchored: no jump
    out = ctl.update(pose_cmd([0.5 + SMALL_STEP, 0, 0]), 400.0)
    assert np.allclose(out.target_pos, held + np.array([SMALL_STEP, 0, 0])) and not out.cutoff


def test_pose_rotation_jump_cuts_off(ctl: SlotController) -> None:
    ctl.update(pose_cmd([0, 0, 0], q=rotz(0.0)), 0.0)
    assert not ctl.update(pose_cmd([0, 0, 0], q=rotz(0.25)), 50.0).cutoff  # below 3 x 0.1 rad
    assert ctl.update(pose_cmd([0, 0, 0], q=rotz(0.25 + 0.35)), 100.0).cutoff


def test_twist_jump_cuts_off_until_zero_velocity(ctl: SlotController) -> None:
    here = ctl.update(twist_cmd(v=(0.2, 0, 0), t_recv=0.0), 0.0).target_pos
    out = ctl.update(twist_cmd(v=(4.0, 0, 0), t_recv=50.0), 50.0)  # 0.2 m/tick > 3 x 0.05
    assert out.cutoff and np.allclose(out.target_pos, here)
    assert ctl.update(twist_cmd(v=(0.2, 0, 0), t_recv=100.0), 100.0).cutoff  # still off
    assert ctl.update(twist_cmd(t_recv=0.0), 1000.0).cutoff  # a stale zero does not re-arm
    assert not ctl.update(twist_cmd(t_recv=150.0), 150.0).cutoff  # a fresh zero does
    out = ctl.update(twist_cmd(v=(0.2, 0, 0), t_recv=200.0), 200.0)
    assert np.allclose(out.target_pos, here + np.array([0.2 * DT, 0, 0]))


def test_cutoff_can_be_disabled(uncut: SlotController) -> None:
    uncut.update(pose_cmd([0, 0, 0]), 0.0)
    assert not uncut.update(pose_cmd([0.5, 0, 0]), 50.0).cutoff


def test_clamped_flag(ctl: SlotController) -> None:
    ctl.update(pose_cmd([0, 0, 0]), 0.0)
    assert not ctl.clamped
    z = -E0[2] - 0.01  # desired 1 cm below the floor of the workspace, reached in small steps
    for k in range(1, 60):
        out = ctl.update(pose_cmd([0, 0, max(z, -SMALL_STEP * k)]), 50.0 * k)
    assert out.clamped and out.target_pos[2] == 0.0 and not out.cutoff
    assert not ctl.update(pose_cmd([0, 0, -E0[2] + 0.1]), 5000.0).clamped


# ---------------------------------------------------------------- batch == N slot controllers

N_SLOTS = 3
finite = st.floats(-1.5, 1.5, allow_nan=False, allow_infinity=False)
vec3 = st.lists(finite, min_size=3, max_size=3)
small3 = st.lists(st.floats(-0.03, 0.03), min_size=3, max_size=3)
quat4 = st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4)


@st.composite
def commands(draw: st.DrawFn, k: int) -> SessionCommand | None:
    kind = draw(st.sampled_from(["none", "pose", "pose", "pose_small", "twist", "twist_zero"]))
    t = draw(st.floats(0.0, 400.0))
    g = draw(st.booleans())
    if kind == "none":
        return None
    if kind.startswith("pose"):
        p = draw(small3) if kind == "pose_small" else draw(vec3)
        q = draw(quat4)
        return SessionCommand(seq=k, t_sent=t, t_recv=k * 50.0 - t, mode="pose", pose=Pose(p=p, q=q),
                              engaged=draw(st.booleans()) or kind == "pose_small", gripper_closed=g)
    v, w = ([0.0] * 3, [0.0] * 3) if kind == "twist_zero" else (draw(vec3), draw(vec3))
    twist = None if draw(st.integers(0, 9)) == 0 else Twist(v=v, w=w)
    return SessionCommand(seq=k, t_sent=t, t_recv=k * 50.0 - t, mode="twist", twist=twist, gripper_closed=g)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.lists(st.integers(0, 6), min_size=N_SLOTS, max_size=N_SLOTS),
            st.lists(st.booleans(), min_size=N_SLOTS, max_size=N_SLOTS),
        ),
        min_size=1,
        max_size=25,
    ),
    st.data(),
)
def test_batch_controller_equals_slot_controllers(ticks, data) -> None:
    limits = ControlLimits(workspace_min=(-0.5, -0.5, 0.0), workspace_max=(0.5, 0.5, 1.0),
                           max_lin_speed=1.0, max_ang_speed=2.0)
    singles = [SlotController(limits, DT) for _ in range(N_SLOTS)]
    batch = BatchController(limits, N_SLOTS, DT)
    for s in range(N_SLOTS):
        start_q = quat.normalize(np.array([0.1 * s, 1.0, 0.2, -0.1]))
        singles[s].reset(E0 + 0.1 * s, start_q)
        batch.reset(s, E0 + 0.1 * s, start_q)
    for k, (_kinds, active) in enumerate(ticks):
        cmds = [data.draw(commands(k)) for _ in range(N_SLOTS)]
        pos, q, g = batch.update(cmds, np.array(active), now_ms=k * 50.0)
        for s in range(N_SLOTS):
            if not active[s]:
                continue
            out = singles[s].update(cmds[s], now_ms=k * 50.0)
            assert np.allclose(pos[s], out.target_pos, rtol=0, atol=1e-9)
            assert min(np.abs(q[s] - out.target_quat).max(), np.abs(q[s] + out.target_quat).max()) < 1e-9
            assert g[s] == out.gripper
            assert (batch.cutoff[s], batch.clamped[s], batch.engaged[s]) == (out.cutoff, out.clamped,
                                                                           singles[s].engaged)
            event(f"cutoff={out.cutoff} clamped={out.clamped}")


def test_batch_controller_inactive_slots_hold() -> None:
    batch = BatchController(LIMITS, 2, DT)
    batch.reset(0, E0, QE0)
    batch.reset(1, E0, QE0)
    batch.update([pose_cmd([0, 0, 0]), pose_cmd([0, 0, 0])], np.array([True, True]), 0.0)
    pos, _, _ = batch.update([pose_cmd([SMALL_STEP, 0, 0])] * 2, np.array([True, False]), 50.0)
    assert np.allclose(pos[0], E0 + np.array([SMALL_STEP, 0, 0])) and np.allclose(pos[1], E0)

"""Operator command → end-effector target, one controller per slot (pure: no MuJoCo, no clock).

Pose mode is clutched and absolute: on the engage rising edge we anchor the device pose D0 and the
current target E0; while engaged the target is E0 + (p − p0) and (q ⊗ q0⁻¹) ⊗ qE0, a function of
the latest device pose only, so a lost or late message never accumulates drift. Disengaged, the
target holds; re-engaging re-anchors (the operator can re-centre the device). Twist mode integrates
velocities each tick and stops when the latest command is older than the dead-man timeout.
Always, the target is clamped to the task workspace and moves at most max speed × dt per tick.

Safety cut-off (a dropped phone, a glitching tracker): when the commanded target jumps by more than
`cutoff_factor` × the per-tick speed limit in one tick (pose: the device moved that far since the
previous tick; twist: velocity × dt), control of the slot is disabled: the target and gripper hold
until the operator re-engages (pose: releases the clutch, so the next engage re-anchors; twist:
sends a zero velocity). `cutoff` and `clamped` (the target hit the workspace box) are exposed per
slot so the worker can show them to the operator.

Multi-arm tasks: one controller row per arm (row = slot x A + arm, `arms=A`), each row with its own
arm's workspace box (`TaskSpec.workspace_of`), cut-off and clamp: one arm's glitch never stops the
other.

`BatchController` does this for all N slots of a worker with numpy (one set of array operations
per tick instead of N Python controllers). Its per-slot reference, the oracle the unit tests check
it against, is `tests/unit/slot_controller.py`; norms are written out (`quat.norm3`) so both take
the same branch at every threshold.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from protocol import quat
from protocol.messages import SessionCommand

DEADMAN_MS = 250.0
CUTOFF_FACTOR = 3.0  # a one-tick jump beyond 3x the per-tick speed limit disables control


class Limits(Protocol):
    """The per-task limits: what the controllers and the tick core need from a task.

    The one limits type of the worker: a `TaskSpec` satisfies it, and so does `ControlLimits`
    (plain values, for tests and tools). `dt` is the control tick (1 / the task's rate).
    """

    @property
    def workspace_min(self) -> tuple[float, float, float]: ...
    @property
    def workspace_max(self) -> tuple[float, float, float]: ...
    @property
    def max_lin_speed(self) -> float: ...
    @property
    def max_ang_speed(self) -> float: ...
    @property
    def dt(self) -> float: ...


@dataclass(frozen=True)
class ControlLimits:
    """`Limits` as plain values."""

    workspace_min: tuple[float, float, float]
    workspace_max: tuple[float, float, float]
    max_lin_speed: float
    max_ang_speed: float
    dt: float = 0.05


class _Thresholds:
    """Per-tick limits derived once from a task's limits (shared by both controllers)."""

    def __init__(self, limits: Limits, dt: float | None, cutoff_factor: float | None) -> None:
        self.lo = np.asarray(limits.workspace_min, dtype=float)
        self.hi = np.asarray(limits.workspace_max, dtype=float)
        self.dt = float(dt if dt is not None else limits.dt)
        self.max_step = float(limits.max_lin_speed) * self.dt
        self.max_turn = float(limits.max_ang_speed) * self.dt
        factor = np.inf if cutoff_factor is None else float(cutoff_factor)
        self.cut_step2 = (factor * self.max_step) ** 2  # squared: compared with written-out |d|²
        self.cut_turn2 = (factor * self.max_turn) ** 2
        # A rotation dq exceeds angle a iff |dq_xyz| > tan(a/2)·|dq_w| (no arctan needed).
        half = factor * self.max_turn / 2
        self.cut_tan2 = np.inf if half >= np.pi / 2 else float(np.tan(half)) ** 2


def _sq3(v: np.ndarray) -> np.ndarray:
    out: np.ndarray = v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1] + v[..., 2] * v[..., 2]
    return out


class _Limited:
    """What both controllers keep from the task: workspace, per-tick limits, dead-man, cut-off."""

    def __init__(
        self,
        limits: Limits,
        dt: float | None = None,
        deadman_ms: float = DEADMAN_MS,
        cutoff_factor: float | None = CUTOFF_FACTOR,
    ) -> None:
        self._th = th = _Thresholds(limits, dt, cutoff_factor)
        self.lo, self.hi, self.dt = th.lo, th.hi, th.dt
        self.max_step, self.max_turn = th.max_step, th.max_turn
        self.deadman_ms = deadman_ms


class BatchController(_Limited):
    """All N slots' controllers as arrays: `update` equals N per-slot `SlotController.update` calls.

    Per tick only the command fields are read per slot (Python attribute reads into lists); the
    clutch, twist integration, dead-man, cut-off, workspace clamp and speed limits are numpy over
    (n, ·) arrays. Inactive slots are not updated (as the worker calls no controller for them).
    """

    def __init__(
        self,
        limits: Limits,
        n: int,
        dt: float | None = None,
        deadman_ms: float = DEADMAN_MS,
        cutoff_factor: float | None = CUTOFF_FACTOR,
        arms: int = 1,
    ) -> None:
        """`arms` > 1: n slots of a multi-arm task, n x arms rows, arm a's rows bounded by
        `limits.workspace_of(a)`."""
        super().__init__(limits, dt, deadman_ms, cutoff_factor)
        if arms > 1:
            boxes = [limits.workspace_of(a) for a in range(arms)]  # type: ignore[attr-defined]
            self.lo = np.tile(np.array([b[0] for b in boxes], dtype=float), (n, 1))
            self.hi = np.tile(np.array([b[1] for b in boxes], dtype=float), (n, 1))
            n = n * arms
        self.n = n
        centre = np.clip((self.lo + self.hi) / 2, self.lo, self.hi)
        self.pos = np.tile(centre, (n, 1)) if centre.ndim == 1 else centre
        self.quat = np.tile(quat.IDENTITY, (n, 1))
        self.gripper = np.zeros(n)
        self.engaged = np.zeros(n, dtype=bool)
        self.cutoff = np.zeros(n, dtype=bool)  # control disabled until the operator re-engages
        self.clamped = np.zeros(n, dtype=bool)  # commanded target outside the workspace last tick
        self._dev0_p, self._dev0_q = np.zeros((n, 3)), np.tile(quat.IDENTITY, (n, 1))
        self._tgt0_p, self._tgt0_q = self.pos.copy(), self.quat.copy()
        self._prev_p, self._prev_q = np.zeros((n, 3)), np.tile(quat.IDENTITY, (n, 1))

    def reset(self, slot: int, ee_pos: np.ndarray, ee_quat: np.ndarray) -> None:
        """Start slot from the robot's current TCP pose (call after every slot reset)."""
        lo, hi = (self.lo, self.hi) if self.lo.ndim == 1 else (self.lo[slot], self.hi[slot])
        self.pos[slot] = np.clip(np.asarray(ee_pos, dtype=float), lo, hi)
        q = quat.normalize(ee_quat)
        self.quat[slot] = -q if q[0] < 0 else q
        self.gripper[slot] = 0.0
        self.engaged[slot] = self.cutoff[slot] = self.clamped[slot] = False

    def update(
        self, cmds: list[SessionCommand | None], active: np.ndarray, now_ms: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Targets of every slot after this tick: pos (n, 3), quat (n, 4) wxyz w >= 0, gripper (n,).

        cmds[i] is slot i's latest command (None: none yet); active (n,) bool selects the slots to
        update. Returns copies.
        """
        n, th = self.n, self._th
        active = np.asarray(active, dtype=bool)
        has, is_pose, pose_eng, tw_ok = (np.zeros(n, dtype=bool) for _ in range(4))
        closed = np.zeros(n, dtype=bool)
        t_recv = np.zeros(n)
        p_rows: list[list[float]] = [_ZERO3] * n
        q_rows: list[list[float]] = [_ID4] * n
        v_rows: list[list[float]] = [_ZERO3] * n
        w_rows: list[list[float]] = [_ZERO3] * n
        for i in np.flatnonzero(active).tolist():
            cmd = cmds[i]
            if cmd is None:
                continue
            has[i], closed[i] = True, cmd.gripper_closed
            if cmd.mode == "pose":
                is_pose[i] = True
                if cmd.pose is not None and cmd.engaged:
                    pose_eng[i] = True
                    p_rows[i], q_rows[i] = cmd.pose.p, cmd.pose.q
            elif cmd.twist is not None:
                tw_ok[i], t_recv[i] = True, cmd.t_recv
                v_rows[i], w_rows[i] = cmd.twist.v, cmd.twist.w
        p = np.array(p_rows, dtype=float)
        q = quat.normalize_batch(np.array(q_rows, dtype=float))
        v_raw, w_raw = np.array(v_rows, dtype=float), np.array(w_rows, dtype=float)
        v, w = v_raw * self.dt, w_raw * self.dt
        pose = has & is_pose
        fresh = has & ~is_pose & tw_ok & ~(now_ms - t_recv > self.deadman_ms)

        # Cut-off release (before this tick's mode logic), then who leaves pose mode.
        released = (pose & ~pose_eng) | (fresh & (_sq3(v_raw) == 0.0) & (_sq3(w_raw) == 0.0))
        self.cutoff &= ~released
        self.engaged &= ~(has & (~is_pose | self.cutoff | ~pose_eng))
        live = has & ~self.cutoff

        desired_p, desired_q = self.pos.copy(), self.quat.copy()
        # Pose: anchor on the rising edge, else check the device jump and follow the anchor.
        follow = live & pose_eng
        anchor = follow & ~self.engaged
        follow &= ~anchor
        if anchor.any():
            self._dev0_p[anchor], self._dev0_q[anchor] = p[anchor], q[anchor]
            self._prev_p[anchor], self._prev_q[anchor] = p[anchor], q[anchor]
            self._tgt0_p[anchor], self._tgt0_q[anchor] = self.pos[anchor], self.quat[anchor]
            self.engaged |= anchor
        dq = quat.mul_batch(q, quat.conj_batch(self._prev_q))
        jumped = follow & (
            (_sq3(p - self._prev_p) > th.cut_step2) | (_sq3(dq[:, 1:]) > th.cut_tan2 * (dq[:, 0] * dq[:, 0]))
        )
        self.cutoff |= jumped
        self.engaged &= ~jumped
        follow &= ~jumped
        self._prev_p[follow], self._prev_q[follow] = p[follow], q[follow]
        tracking = anchor | follow
        if tracking.any():
            rel = quat.mul_batch(quat.mul_batch(q, quat.conj_batch(self._dev0_q)), self._tgt0_q)
            desired_p[tracking] = (self._tgt0_p + (p - self._dev0_p))[tracking]
            desired_q[tracking] = rel[tracking]
        # Twist: integrate fresh velocities unless they jump.
        twist = live & fresh
        jumped = twist & ((_sq3(v) > th.cut_step2) | (_sq3(w) > th.cut_turn2))
        self.cutoff |= jumped
        twist &= ~jumped
        if twist.any():
            desired_p[twist] = (self.pos + v)[twist]
            desired_q[twist] = quat.mul_batch(quat.from_rotvec_batch(w), self.quat)[twist]
        grip = has & ~self.cutoff
        self.gripper[grip] = closed[grip].astype(float)
        self._move_towards(active, desired_p, desired_q)
        return self.pos.copy(), self.quat.copy(), self.gripper.copy()

    def _move_towards(self, active: np.ndarray, desired_p: np.ndarray, desired_q: np.ndarray) -> None:
        lo, hi = self.lo, self.hi
        self.clamped[active] = np.any((desired_p < lo) | (desired_p > hi), axis=1)[active]
        step = np.clip(desired_p, lo, hi) - self.pos
        dist = quat.norm3(step)
        fast = dist > self.max_step
        step[fast] = step[fast] * (self.max_step / dist[fast])[:, None]
        self.pos[active] = np.clip(self.pos + step, lo, hi)[active]
        turn = quat.to_rotvec_batch(quat.mul_batch(desired_q, quat.conj_batch(self.quat)))
        angle = quat.norm3(turn)
        fast = angle > self.max_turn
        turn[fast] = turn[fast] * (self.max_turn / angle[fast])[:, None]
        moves = active & (angle > 0.0)
        if moves.any():
            new = quat.normalize_batch(quat.mul_batch(quat.from_rotvec_batch(turn), self.quat))
            new = np.where(new[:, :1] < 0, -new, new)
            self.quat[moves] = new[moves]


_ZERO3 = [0.0, 0.0, 0.0]
_ID4 = [1.0, 0.0, 0.0, 0.0]

"""Operator command → end-effector target, one controller per slot (pure: no MuJoCo, no clock).

Pose mode is clutched and absolute: on the engage rising edge we anchor the device pose D0 and the
current target E0; while engaged the target is E0 + (p − p0) and (q ⊗ q0⁻¹) ⊗ qE0, a function of
the latest device pose only, so a lost or late message never accumulates drift. Disengaged, the
target holds; re-engaging re-anchors (the operator can re-centre the device). Twist mode integrates
velocities each tick and stops when the latest command is older than the dead-man timeout.
Always, the target is clamped to the task workspace and moves at most max speed × dt per tick.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from protocol.messages import SessionCommand
from worker import quat

DEADMAN_MS = 250.0


class Limits(Protocol):
    """What the controller needs from a task (a `TaskSpec` satisfies it)."""

    workspace_min: tuple[float, float, float]
    workspace_max: tuple[float, float, float]
    max_lin_speed: float
    max_ang_speed: float


@dataclass(frozen=True)
class ControlLimits:
    workspace_min: tuple[float, float, float]
    workspace_max: tuple[float, float, float]
    max_lin_speed: float
    max_ang_speed: float


@dataclass(frozen=True)
class ControlOutput:
    target_pos: np.ndarray  # (3,) world, m
    target_quat: np.ndarray  # (4,) w, x, y, z; w >= 0
    gripper: float  # 0 open .. 1 closed


class SlotController:
    """Turns the latest `SessionCommand` of one slot into a TCP target, once per tick."""

    def __init__(self, limits: Limits, dt: float | None = None, deadman_ms: float = DEADMAN_MS) -> None:
        self.lo = np.asarray(limits.workspace_min, dtype=float)
        self.hi = np.asarray(limits.workspace_max, dtype=float)
        self.dt = float(dt if dt is not None else getattr(limits, "dt", 0.05))
        self.max_step = float(limits.max_lin_speed) * self.dt
        self.max_turn = float(limits.max_ang_speed) * self.dt
        self.deadman_ms = deadman_ms
        self.reset(np.clip((self.lo + self.hi) / 2, self.lo, self.hi), quat.IDENTITY)

    def reset(self, ee_pos: np.ndarray, ee_quat: np.ndarray) -> None:
        """Start from the robot's current TCP pose (call after every slot reset)."""
        self.pos = np.clip(np.asarray(ee_pos, dtype=float), self.lo, self.hi)
        self.quat = self._canonical(quat.normalize(ee_quat))
        self.gripper = 0.0
        self._engaged = False
        self._device0: tuple[np.ndarray, np.ndarray] | None = None
        self._target0: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def engaged(self) -> bool:
        return self._engaged

    def update(self, cmd: SessionCommand | None, now_ms: float) -> ControlOutput:
        desired_pos, desired_quat = self.pos, self.quat
        if cmd is not None:
            self.gripper = 1.0 if cmd.gripper_closed else 0.0
            if cmd.mode == "pose":
                desired_pos, desired_quat = self._pose(cmd)
            else:
                self._engaged = False  # leaving pose mode: the next engage re-anchors
                desired_pos, desired_quat = self._twist(cmd, now_ms)
        self._move_towards(desired_pos, desired_quat)
        return ControlOutput(self.pos.copy(), self.quat.copy(), self.gripper)

    # ------------------------------------------------------------ modes

    def _pose(self, cmd: SessionCommand) -> tuple[np.ndarray, np.ndarray]:
        if cmd.pose is None or not cmd.engaged:
            self._engaged = False
            return self.pos, self.quat
        p = np.asarray(cmd.pose.p, dtype=float)
        q = quat.normalize(np.asarray(cmd.pose.q, dtype=float))
        if not self._engaged or self._device0 is None or self._target0 is None:
            self._device0 = (p, q)
            self._target0 = (self.pos.copy(), self.quat.copy())
            self._engaged = True
        (p0, q0), (e0, qe0) = self._device0, self._target0
        return e0 + (p - p0), quat.mul(quat.mul(q, quat.conj(q0)), qe0)

    def _twist(self, cmd: SessionCommand, now_ms: float) -> tuple[np.ndarray, np.ndarray]:
        if cmd.twist is None or now_ms - cmd.t_recv > self.deadman_ms:
            return self.pos, self.quat
        v = np.asarray(cmd.twist.v, dtype=float)
        w = np.asarray(cmd.twist.w, dtype=float)
        return self.pos + v * self.dt, quat.mul(quat.from_rotvec(w * self.dt), self.quat)

    # ------------------------------------------------------------ limits

    def _move_towards(self, desired_pos: np.ndarray, desired_quat: np.ndarray) -> None:
        step = np.clip(desired_pos, self.lo, self.hi) - self.pos
        dist = float(np.linalg.norm(step))
        if dist > self.max_step:
            step *= self.max_step / dist
        self.pos = np.clip(self.pos + step, self.lo, self.hi)
        turn = quat.to_rotvec(quat.mul(desired_quat, quat.conj(self.quat)))
        angle = float(np.linalg.norm(turn))
        if angle > self.max_turn:
            turn *= self.max_turn / angle
        if angle > 0.0:
            self.quat = self._canonical(quat.normalize(quat.mul(quat.from_rotvec(turn), self.quat)))

    @staticmethod
    def _canonical(q: np.ndarray) -> np.ndarray:
        return -q if q[0] < 0 else q

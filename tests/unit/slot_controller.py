"""The per-slot reference controller: the oracle `worker.control.BatchController` is checked against.

Written one slot at a time with plain control flow (no masks), so that the batch controller's
array logic has an independent statement of the same rules to agree with (tests/unit/test_control.py).
It is not used by the worker; it shares only the thresholds (`_Limited`) with the batch version.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol import quat
from protocol.messages import SessionCommand
from worker.control import CUTOFF_FACTOR, DEADMAN_MS, Limits, _Limited, _sq3


@dataclass(frozen=True)
class ControlOutput:
    target_pos: np.ndarray  # (3,) world, m
    target_quat: np.ndarray  # (4,) w, x, y, z; w >= 0
    gripper: float  # 0 open .. 1 closed
    cutoff: bool = False  # control disabled by the velocity cut-off until the operator re-engages
    clamped: bool = False  # the commanded target was outside the workspace this tick


class SlotController(_Limited):
    """Turns the latest `SessionCommand` of one slot into a TCP target, once per tick."""

    def __init__(
        self,
        limits: Limits,
        dt: float | None = None,
        deadman_ms: float = DEADMAN_MS,
        cutoff_factor: float | None = CUTOFF_FACTOR,
    ) -> None:
        super().__init__(limits, dt, deadman_ms, cutoff_factor)
        self.reset(np.clip((self.lo + self.hi) / 2, self.lo, self.hi), quat.IDENTITY)

    def reset(self, ee_pos: np.ndarray, ee_quat: np.ndarray) -> None:
        """Start from the robot's current TCP pose (call after every slot reset)."""
        self.pos = np.clip(np.asarray(ee_pos, dtype=float), self.lo, self.hi)
        self.quat = self._canonical(quat.normalize(ee_quat))
        self.gripper = 0.0
        self._engaged = False
        self._device0: tuple[np.ndarray, np.ndarray] | None = None
        self._target0: tuple[np.ndarray, np.ndarray] | None = None
        self._device_prev: tuple[np.ndarray, np.ndarray] | None = None
        self._cutoff = False
        self._clamped = False

    @property
    def engaged(self) -> bool:
        return self._engaged

    @property
    def cutoff(self) -> bool:
        """Control disabled by the velocity cut-off; cleared when the operator re-engages."""
        return self._cutoff

    @property
    def clamped(self) -> bool:
        """The commanded target was outside the workspace on the last update."""
        return self._clamped

    def update(self, cmd: SessionCommand | None, now_ms: float) -> ControlOutput:
        desired_pos, desired_quat = self.pos, self.quat
        if cmd is not None:
            if self._cutoff and self._releases(cmd, now_ms):
                self._cutoff = False
            if cmd.mode != "pose" or self._cutoff:
                self._engaged = False  # leaving pose mode or cut off: the next engage re-anchors
            if not self._cutoff:
                if cmd.mode == "pose":
                    desired_pos, desired_quat = self._pose(cmd)
                else:
                    desired_pos, desired_quat = self._twist(cmd, now_ms)
            if not self._cutoff:  # (the mode may just have tripped it)
                self.gripper = 1.0 if cmd.gripper_closed else 0.0
        self._move_towards(desired_pos, desired_quat)
        return ControlOutput(self.pos.copy(), self.quat.copy(), self.gripper, self._cutoff, self._clamped)

    def _releases(self, cmd: SessionCommand, now_ms: float) -> bool:
        """Does this command re-arm a cut-off slot? Clutch released, or a fresh zero twist."""
        if cmd.mode == "pose":
            return cmd.pose is None or not cmd.engaged
        if cmd.twist is None or now_ms - cmd.t_recv > self.deadman_ms:
            return False
        v, w = np.asarray(cmd.twist.v, dtype=float), np.asarray(cmd.twist.w, dtype=float)
        return bool(_sq3(v) == 0.0 and _sq3(w) == 0.0)

    # ------------------------------------------------------------ modes

    def _pose(self, cmd: SessionCommand) -> tuple[np.ndarray, np.ndarray]:
        if cmd.pose is None or not cmd.engaged:
            self._engaged = False
            return self.pos, self.quat
        p = np.asarray(cmd.pose.p, dtype=float)
        q = quat.normalize(np.asarray(cmd.pose.q, dtype=float))
        if not self._engaged or self._device0 is None or self._target0 is None or self._device_prev is None:
            self._device0 = self._device_prev = (p, q)
            self._target0 = (self.pos.copy(), self.quat.copy())
            self._engaged = True
        else:
            pp, qp = self._device_prev
            dq = quat.mul(q, quat.conj(qp))
            if _sq3(p - pp) > self._th.cut_step2 or _sq3(dq[1:]) > self._th.cut_tan2 * (dq[0] * dq[0]):
                self._cutoff, self._engaged = True, False  # the device jumped: hold until re-engaged
                return self.pos, self.quat
            self._device_prev = (p, q)
        (p0, q0), (e0, qe0) = self._device0, self._target0
        return e0 + (p - p0), quat.mul(quat.mul(q, quat.conj(q0)), qe0)

    def _twist(self, cmd: SessionCommand, now_ms: float) -> tuple[np.ndarray, np.ndarray]:
        if cmd.twist is None or now_ms - cmd.t_recv > self.deadman_ms:
            return self.pos, self.quat
        v = np.asarray(cmd.twist.v, dtype=float) * self.dt
        w = np.asarray(cmd.twist.w, dtype=float) * self.dt
        if _sq3(v) > self._th.cut_step2 or _sq3(w) > self._th.cut_turn2:
            self._cutoff = True
            return self.pos, self.quat
        return self.pos + v, quat.mul(quat.from_rotvec(w), self.quat)

    # ------------------------------------------------------------ limits

    def _move_towards(self, desired_pos: np.ndarray, desired_quat: np.ndarray) -> None:
        self._clamped = bool(np.any(desired_pos < self.lo) or np.any(desired_pos > self.hi))
        step = np.clip(desired_pos, self.lo, self.hi) - self.pos
        dist = float(quat.norm3(step))
        if dist > self.max_step:
            step *= self.max_step / dist
        self.pos = np.clip(self.pos + step, self.lo, self.hi)
        turn = quat.to_rotvec(quat.mul(desired_quat, quat.conj(self.quat)))
        angle = float(quat.norm3(turn))
        if angle > self.max_turn:
            turn *= self.max_turn / angle
        if angle > 0.0:
            self.quat = self._canonical(quat.normalize(quat.mul(quat.from_rotvec(turn), self.quat)))

    @staticmethod
    def _canonical(q: np.ndarray) -> np.ndarray:
        return -q if q[0] < 0 else q

"""A robot station's limits and the bounded-acceleration tracker between the controller and the arm.

Pure: numbers in, numbers out, no driver and no clock. All quantities are in the robot's base frame
(metres, radians, seconds). The controller (`worker.control.BatchController`) already bounds the
target to the workspace box and the speed per tick; a physical arm also needs bounded acceleration,
so `Tracker` follows the controller's target with both speed and acceleration capped and brakes in
time to stop on it (the discrete form of v ≤ sqrt(2·a·d)). The driver's own trajectory generator
(franky's Ruckig) bounds jerk as a second, independent layer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol import quat


@dataclass(frozen=True)
class RobotLimits:
    """What a station allows; satisfies `worker.control.Limits`. Defaults suit a Franka on a table."""

    workspace_min: tuple[float, float, float] = (0.30, -0.30, 0.10)
    workspace_max: tuple[float, float, float] = (0.70, 0.30, 0.60)
    max_lin_speed: float = 0.25  # m/s of the TCP target (the simulation tasks allow 0.5)
    max_ang_speed: float = 1.0  # rad/s
    max_lin_accel: float = 1.0  # m/s²
    max_ang_accel: float = 4.0  # rad/s²
    hz: float = 20.0  # control cycles per second (the client's command rate)
    stale_command_ms: float = 100.0  # no new command within this: hold
    stale_video_ms: float = 500.0  # no camera frame within this: control locked out
    cutoff_factor: float = 3.0  # a one-cycle jump beyond 3x the per-cycle speed limit trips the cut-off
    gripper_max_width: float = 0.08  # m: the state's `gripper` is the opening over this (1 open)

    @property
    def dt(self) -> float:
        return 1.0 / self.hz

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.workspace_min), np.asarray(self.workspace_max)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(lo < hi):
            raise ValueError(
                f"workspace_min {self.workspace_min} must be below workspace_max {self.workspace_max}"
            )
        for name in ("max_lin_speed", "max_ang_speed", "max_lin_accel", "max_ang_accel", "hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value}")


def _bounded_step(
    remaining: np.ndarray, velocity: np.ndarray, vmax: float, amax: float, dt: float
) -> np.ndarray:
    """The next velocity towards `remaining` (a displacement): |v| ≤ vmax, |Δv| ≤ amax·dt, braking."""
    dist = float(quat.norm3(remaining))
    if dist < 1e-12:
        wanted = np.zeros(3)
    else:
        # Fastest speed v from which steps v, v-δ, ..., v-nδ (δ = a·dt) cover at most `dist`: the
        # discrete form of v ≤ sqrt(2·a·d). n from the continuous bound, then v exactly for that n.
        dv_max, span = amax * dt, dist / dt
        n = math.floor((math.sqrt(1.0 + 8.0 * span / dv_max) - 1.0) / 2.0)
        speed = min(vmax, (span + dv_max * n * (n + 1) / 2.0) / (n + 1), span)
        wanted = remaining * (speed / dist)
    dv = wanted - velocity
    dv_norm = float(quat.norm3(dv))
    if dv_norm > amax * dt:
        dv *= amax * dt / dv_norm
    v = velocity + dv
    v_norm = float(quat.norm3(v))
    if v_norm > vmax:
        v *= vmax / v_norm
    return v


class Tracker:
    """Follows a pose target with bounded linear/angular speed and acceleration, inside the box."""

    def __init__(self, limits: RobotLimits) -> None:
        self.limits = limits
        self.lo = np.asarray(limits.workspace_min, dtype=float)
        self.hi = np.asarray(limits.workspace_max, dtype=float)
        self.reset(np.clip((self.lo + self.hi) / 2, self.lo, self.hi), quat.IDENTITY)

    def reset(self, pos: np.ndarray, q: np.ndarray) -> None:
        """Start at rest at the arm's measured pose (clamped into the box)."""
        self.pos = np.clip(np.asarray(pos, dtype=float), self.lo, self.hi)
        self.quat = quat.normalize(np.asarray(q, dtype=float))
        self.vel = np.zeros(3)
        self.omega = np.zeros(3)

    def halt(self) -> None:
        """Forget the velocity (after a stop: the arm is at rest where it stopped)."""
        self.vel = np.zeros(3)
        self.omega = np.zeros(3)

    def step(self, target_pos: np.ndarray, target_quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lim, dt = self.limits, self.limits.dt
        goal = np.clip(np.asarray(target_pos, dtype=float), self.lo, self.hi)
        self.vel = _bounded_step(goal - self.pos, self.vel, lim.max_lin_speed, lim.max_lin_accel, dt)
        new = self.pos + self.vel * dt
        clipped = np.clip(new, self.lo, self.hi)
        self.vel[clipped != new] = 0.0  # hit a wall: that axis stops
        self.pos = clipped
        turn = quat.to_rotvec(quat.mul(quat.normalize(target_quat), quat.conj(self.quat)))
        self.omega = _bounded_step(turn, self.omega, lim.max_ang_speed, lim.max_ang_accel, dt)
        if float(quat.norm3(self.omega)) > 0.0:
            self.quat = quat.normalize(quat.mul(quat.from_rotvec(self.omega * dt), self.quat))
        if self.quat[0] < 0:
            self.quat = -self.quat
        return self.pos.copy(), self.quat.copy()

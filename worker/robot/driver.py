"""The driver interface: what the robot worker needs from one physical arm, and what it reads back.

A driver is a thin shell around a vendor client (franky for Franka arms): it turns the core's pose
targets into motions and reports the arm's state, including its own error (reflex) state, as plain
values. It decides nothing: every safety decision is in `worker.robot.core`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

# Modes in which the arm does not follow commands until it is recovered (libfranka's RobotMode).
FAULT_MODES = frozenset({"reflex", "user_stopped", "automatic_error_recovery", "other", "disconnected"})


@dataclass(frozen=True)
class RobotReading:
    """One snapshot of the arm, taken by the driver (positions in the robot's base frame)."""

    q: tuple[float, ...]  # joint positions, rad
    dq: tuple[float, ...]  # joint velocities, rad/s
    ee_pos: np.ndarray  # (3,) m
    ee_quat: np.ndarray  # (4,) w, x, y, z
    gripper_width: float  # m
    mode: str  # libfranka's robot mode, lower case: idle, move, guiding, reflex, user_stopped, ...
    robot_time_s: float  # the robot's own clock (franka::RobotState::time), s
    errors: tuple[str, ...] = field(default=())  # active error names (e.g. "cartesian_reflex")
    message: str = ""  # the vendor's exception text, if a motion was aborted

    @property
    def faulted(self) -> bool:
        return bool(self.errors or self.message) or self.mode in FAULT_MODES


class Driver(Protocol):
    """One arm (and its gripper). Calls come from the robot worker's control thread only."""

    name: str
    max_gripper_width: float

    def connect(self) -> None:
        """Connect to the arm; raises if it cannot be reached."""

    def read(self) -> RobotReading:
        """The arm's current state; a lost connection is a reading with mode `disconnected`. Its
        `robot_time_s` is the arm's clock as received: a clock that stands still tells the core that
        the state froze, so a driver never makes it up."""

    def move_to(self, pos: np.ndarray, quat: np.ndarray) -> None:
        """Move the TCP towards this pose (absolute, base frame, quat wxyz); replaces any motion."""

    def stop(self) -> None:
        """Bring the arm to rest now, where it is."""

    def set_gripper(self, closed: bool) -> None:
        """Close (grasp) or open the gripper; returns at once."""

    def recover(self, reconnect: bool = False) -> bool:
        """Run the arm's error recovery; True once it can move again. With `reconnect` (the core saw
        the arm's clock stand still, or the connection was lost), first replace the connection to the
        arm with a new one to the same host: the old one's state no longer updates."""

    def close(self) -> None:
        """Stop and disconnect."""

"""The recorded action: a normalized delta end-effector pose plus gripper, as robomimic expects.

`action = [Δp / max_step, rotvec(q ⊗ q_prev⁻¹) / max_turn, 2·gripper − 1]`, clipped to [-1, 1], where
max_step and max_turn are the task's per-tick speed limits. The worker applies `decode(encode(...))`
rather than the controller's raw target, so live control and replay go through the same arithmetic
and a replay from the recorded initial state reproduces every recorded state exactly.
"""

from __future__ import annotations

import numpy as np

from worker import quat

ACTION_DIM = 7


def encode(
    prev_pos: np.ndarray,
    prev_quat: np.ndarray,
    pos: np.ndarray,
    q: np.ndarray,
    gripper: float,
    max_step: float,
    max_turn: float,
) -> np.ndarray:
    dp = (np.asarray(pos, dtype=float) - prev_pos) / max_step
    dr = quat.to_rotvec(quat.mul(q, quat.conj(prev_quat))) / max_turn
    return np.clip(np.concatenate([dp, dr, [2.0 * gripper - 1.0]]), -1.0, 1.0)


def decode(
    prev_pos: np.ndarray, prev_quat: np.ndarray, action: np.ndarray, max_step: float, max_turn: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """Target pose and gripper (0 open .. 1 closed) that `action` asks for from the previous target."""
    pos = prev_pos + action[:3] * max_step
    q = quat.normalize(quat.mul(quat.from_rotvec(action[3:6] * max_turn), prev_quat))
    return pos, q, float((action[6] + 1.0) / 2.0)

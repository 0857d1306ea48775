"""The recorded action: a normalized delta end-effector pose plus gripper, as robomimic expects.

`action = [Δp / max_step, rotvec(q ⊗ q_prev⁻¹) / max_turn, 2·gripper − 1]`, clipped to [-1, 1], where
max_step and max_turn are the task's per-tick speed limits. The worker applies `decode(encode(...))`
rather than the controller's raw target, so live control and replay go through the same arithmetic
and a replay from the recorded initial state reproduces every recorded state exactly.

`encode_batch`/`decode_batch` do the same on (n, ·) rows for all slots of a tick. `decode` is
`decode_batch` of one row, so the worker (batch) and the replay (one row at a time) run the very
same numpy kernels: bit-identical targets whatever SIMD path numpy picks for scalars.
"""

from __future__ import annotations

import math

import numpy as np

from protocol import quat
from protocol.messages import SessionCommand

ACTION_DIM = 7
# What each action dimension means (LeRobot feature names, docs/data.md): normalized deltas of the
# commanded target from the previous commanded target, world frame; gripper -1 open .. +1 closed.
ACTION_NAMES = ("dx", "dy", "dz", "drx", "dry", "drz", "gripper")


def action_names(arms: int = 1) -> tuple[str, ...]:
    """Names of the action's dimensions: ACTION_NAMES for one arm; a multi-arm action concatenates
    each arm's 7 in robot order, named `robot<i>_<name>` (robot0 = the task's first arm)."""
    if arms == 1:
        return ACTION_NAMES
    return tuple(f"robot{i}_{n}" for i in range(arms) for n in ACTION_NAMES)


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
    out: np.ndarray = np.clip(np.concatenate([dp, dr, [2.0 * gripper - 1.0]]), -1.0, 1.0)
    return out


def decode(
    prev_pos: np.ndarray, prev_quat: np.ndarray, action: np.ndarray, max_step: float, max_turn: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """Target pose and gripper (0 open .. 1 closed) that `action` asks for from the previous target."""
    pos, q, g = decode_batch(
        np.asarray(prev_pos, dtype=float)[None],
        np.asarray(prev_quat, dtype=float)[None],
        np.asarray(action, dtype=float)[None],
        max_step,
        max_turn,
    )
    return pos[0], q[0], float(g[0])


def encode_batch(
    prev_pos: np.ndarray,
    prev_quat: np.ndarray,
    pos: np.ndarray,
    q: np.ndarray,
    gripper: np.ndarray,
    max_step: float,
    max_turn: float,
) -> np.ndarray:
    """`encode` of every row: (n, 3), (n, 4), (n, 3), (n, 4), (n,) -> actions (n, 7)."""
    out = np.empty((len(prev_pos), ACTION_DIM))
    out[:, :3] = (np.asarray(pos, dtype=float) - prev_pos) / max_step
    out[:, 3:6] = quat.to_rotvec_batch(quat.mul_batch(q, quat.conj_batch(prev_quat))) / max_turn
    out[:, 6] = 2.0 * np.asarray(gripper, dtype=float) - 1.0
    return np.clip(out, -1.0, 1.0)


def decode_batch(
    prev_pos: np.ndarray, prev_quat: np.ndarray, action: np.ndarray, max_step: float, max_turn: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`decode` of every row: targets pos (n, 3), quat (n, 4) and gripper (n,) from actions (n, 7)."""
    action = np.asarray(action, dtype=float)
    pos = prev_pos + action[:, :3] * max_step
    q = quat.normalize_batch(quat.mul_batch(quat.from_rotvec_batch(action[:, 3:6] * max_turn), prev_quat))
    return pos, q, (action[:, 6] + 1.0) / 2.0


# Raw command layout, per step: pose p(3) q(4) engaged(1), twist v(3) w(3), gripper_closed(1), mode(1)
RAW_ACTION_DIM = 16


_NAN3, _NAN4 = (math.nan,) * 3, (math.nan,) * 4


def raw_row(cmd: SessionCommand | None) -> list[float]:
    """The command as received, flattened (NaN where the mode has no such field), as a list: a
    recording worker makes a row per slot per tick and turns a tick's rows into one array."""
    if cmd is None:
        return [math.nan] * RAW_ACTION_DIM
    pose, twist = cmd.pose, cmd.twist
    out = [
        *(pose.p if pose is not None else _NAN3), *(pose.q if pose is not None else _NAN4),
        float(cmd.engaged),
        *(twist.v if twist is not None else _NAN3), *(twist.w if twist is not None else _NAN3),
        float(cmd.gripper_closed), 0.0 if cmd.mode == "pose" else 1.0,
    ]
    if len(out) != RAW_ACTION_DIM:  # a Pose or Twist built in code is not length-checked
        raise ValueError(f"raw command of {len(out)} values, not {RAW_ACTION_DIM}: {cmd}")
    return out


def raw_command(cmd: SessionCommand | None) -> np.ndarray:
    """`raw_row` as a (RAW_ACTION_DIM,) float64 array."""
    return np.array(raw_row(cmd), dtype=np.float64)

"""Unit-quaternion helpers in numpy (w, x, y, z order, as MuJoCo and the client protocol use).

The controller is a pure core that must not need MuJoCo, so these mirror `mju_mulQuat`,
`mju_negQuat`, `mju_quat2Vel` and `mju_quatIntegrate`; the unit tests check them against MuJoCo.
"""

from __future__ import annotations

import numpy as np

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def normalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q)
    return IDENTITY.copy() if n < 1e-12 else q / n


def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b (apply b, then a)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def conj(q: np.ndarray) -> np.ndarray:
    """Inverse of a unit quaternion."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vector (axis × angle, angle in [0, π]) of a unit quaternion; shortest way round."""
    q = normalize(q)
    if q[0] < 0:
        q = -q
    s = np.linalg.norm(q[1:])
    if s < 1e-12:
        return 2.0 * q[1:]
    return q[1:] * (2.0 * np.arctan2(s, q[0]) / s)


def from_rotvec(r: np.ndarray) -> np.ndarray:
    r = np.asarray(r, dtype=float)
    angle = np.linalg.norm(r)
    if angle < 1e-12:
        return normalize(np.r_[1.0, 0.5 * r])
    return np.r_[np.cos(angle / 2), np.sin(angle / 2) * r / angle]


def angle_between(a: np.ndarray, b: np.ndarray) -> float:
    """Rotation angle (rad) from a to b."""
    return float(np.linalg.norm(to_rotvec(mul(b, conj(a)))))

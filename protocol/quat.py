"""Unit-quaternion helpers in numpy (w, x, y, z order, as MuJoCo and the client protocol use).

The one quaternion module of the code base: the worker's controller, recorded actions and IK, and
the dataset's quality metrics (`to_matrix`) all use it, so there is one convention and one set of
formulas. It lives in protocol/ (layer 0) because poses on the wire are wxyz quaternions.

The controller is a pure core that must not need MuJoCo, so these mirror `mju_mulQuat`,
`mju_negQuat`, `mju_quat2Vel` and `mju_quatIntegrate`; the unit tests check them against MuJoCo.

The `*_batch` functions do the same on (n, 4) / (n, 3) rows with the same arithmetic in the same
order, so a row of a batch equals the single-quaternion result (to the last bit where no
transcendental function is involved). Norms are written out (no BLAS dot) for that reason: the
batch and per-slot controllers must take the same branch at a threshold.
"""

from __future__ import annotations

import numpy as np

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def norm3(v: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis of (..., 3), written out (bit-identical per row)."""
    return np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1] + v[..., 2] * v[..., 2])


def norm4(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.sqrt(w * w + x * x + y * y + z * z)


def normalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    n = norm4(q)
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
    s = norm3(q[1:])
    if s < 1e-12:
        return 2.0 * q[1:]
    return q[1:] * (2.0 * np.arctan2(s, q[0]) / s)


def from_rotvec(r: np.ndarray) -> np.ndarray:
    r = np.asarray(r, dtype=float)
    angle = norm3(r)
    if angle < 1e-12:
        return normalize(np.r_[1.0, 0.5 * r])
    return np.r_[np.cos(angle / 2), np.sin(angle / 2) * r / angle]


def yaw(q: np.ndarray) -> float:
    """Heading about world z of a frame (q wxyz): the angle of its x axis in the horizontal plane."""
    w, x, y, z = q[:4]
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def square_yaw(yaw: float) -> float:
    """A turn about z modulo 90° in [-45°, 45°): the shortest one to the same grasp of a square object."""
    return float((yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4)


def turn_z(yaw: float, q: np.ndarray) -> np.ndarray:
    """q followed by a turn of `yaw` about world z."""
    return mul(np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]), q)


def angle_between(a: np.ndarray, b: np.ndarray) -> float:
    """Rotation angle (rad) from a to b."""
    return float(np.linalg.norm(to_rotvec(mul(b, conj(a)))))


# ---------------------------------------------------------------- batches of rows


def normalize_batch(q: np.ndarray) -> np.ndarray:
    """`normalize` of every row of (n, 4); near-zero rows become the identity."""
    q = np.asarray(q, dtype=float)
    n = norm4(q)[:, None]
    small = n < 1e-12
    if small.any():
        return np.where(small, IDENTITY, q / np.where(small, 1.0, n))
    return q / n


def mul_batch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise Hamilton product of (n, 4) arrays (either may be a single (4,) quaternion)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def conj_batch(q: np.ndarray) -> np.ndarray:
    return np.asarray(q, dtype=float) * _CONJ


_CONJ = np.array([1.0, -1.0, -1.0, -1.0])


def to_rotvec_batch(q: np.ndarray) -> np.ndarray:
    """`to_rotvec` of every row of (n, 4) -> (n, 3)."""
    q = normalize_batch(q)
    q = np.where(q[:, :1] < 0, -q, q)
    v = q[:, 1:]
    s = norm3(v)
    big = s >= 1e-12
    scale = np.where(big, 2.0 * np.arctan2(s, q[:, 0]) / np.where(big, s, 1.0), 2.0)
    return v * scale[:, None]


def from_rotvec_batch(r: np.ndarray) -> np.ndarray:
    """`from_rotvec` of every row of (n, 3) -> (n, 4)."""
    r = np.asarray(r, dtype=float)
    angle = norm3(r)
    small = angle < 1e-12
    out = np.empty((len(r), 4))
    half = angle / 2
    out[:, 0] = np.cos(half)
    out[:, 1:] = np.sin(half)[:, None] * r / np.where(small, 1.0, angle)[:, None]
    if small.any():
        tiny = np.empty((len(r), 4))
        tiny[:, 0] = 1.0
        tiny[:, 1:] = 0.5 * r
        out = np.where(small[:, None], normalize_batch(tiny), out)
    return out


def to_matrix(q: np.ndarray) -> np.ndarray:
    """(…, 4) wxyz quaternions (normalized here; q and −q equal) -> (…, 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n == 0):
        raise ValueError("zero quaternion")
    w, x, y, z = np.moveaxis(q / n, -1, 0)
    r = np.empty((*q.shape[:-1], 3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - w * z)
    r[..., 0, 2] = 2 * (x * z + w * y)
    r[..., 1, 0] = 2 * (x * y + w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - w * x)
    r[..., 2, 0] = 2 * (x * z - w * y)
    r[..., 2, 1] = 2 * (y * z + w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r

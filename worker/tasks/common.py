"""Predicates and reset helpers shared by the task modules (pure functions of model and data)."""

from __future__ import annotations

import math
import weakref

import mujoco
import numpy as np

FINGER_GEOM_BODIES = ("panda0_leftfinger", "panda0_rightfinger")


# Per compiled model: joint name -> qpos address (a name lookup costs more than the success check
# that asks it, and success checks run for every slot every tick).
_QPOS_ADR: weakref.WeakKeyDictionary[mujoco.MjModel, dict[str, int]] = weakref.WeakKeyDictionary()


def free_qpos_adr(model: mujoco.MjModel, joint: str) -> int:
    """qpos address of a free joint (pos 3, then quat wxyz 4)."""
    per_model = _QPOS_ADR.get(model)
    if per_model is None:
        per_model = _QPOS_ADR.setdefault(model, {})
    adr = per_model.get(joint)
    if adr is None:
        adr = per_model[joint] = int(model.jnt_qposadr[model.joint(joint).id])
    return adr


def set_free_pose(
    model: mujoco.MjModel, data: mujoco.MjData, joint: str, pos: np.ndarray, yaw: float = 0.0
) -> None:
    """Place a free body at `pos`, turned by `yaw` about world z, at rest."""
    adr = free_qpos_adr(model, joint)
    data.qpos[adr : adr + 3] = pos
    data.qpos[adr + 3 : adr + 7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
    dof = int(model.jnt_dofadr[model.joint(joint).id])
    data.qvel[dof : dof + 6] = 0.0


def body_pos(model: mujoco.MjModel, data: mujoco.MjData, body: str) -> np.ndarray:
    return data.xpos[model.body(body).id]


def finger_geoms(model: mujoco.MjModel, prefix: str = "") -> tuple[list[int], list[int]]:
    """The collision geoms of each finger (the pad capsules and the tip box) of the arm with this
    name prefix (`scene.arm_prefix`: "" for the first arm)."""
    # numpy, not a loop over every geom in Python: this runs per slot per tick (`grasped` in a stage)
    collide = model.geom_contype != 0
    out = [
        np.flatnonzero((model.geom_bodyid == model.body(prefix + b).id) & collide).tolist()
        for b in FINGER_GEOM_BODIES
    ]
    return out[0], out[1]


def geom_gap(model: mujoco.MjModel, data: mujoco.MjData, a: int, b: int, cap: float = 0.05) -> float:
    """Signed distance between two geoms (negative: penetrating), capped at `cap`."""
    return float(mujoco.mj_geomDistance(model, data, a, b, cap, None))


# Per compiled model, arm prefix and object: finger geom ids, object geom ids, their bounding radii.
_GRASP_GEOMS: weakref.WeakKeyDictionary[mujoco.MjModel, dict[tuple[str, ...], tuple]] = (
    weakref.WeakKeyDictionary()
)


def _rows(ids: list[int]) -> slice | np.ndarray:
    """An index that reads these rows: a slice where the ids are consecutive, else an index array."""
    if ids == list(range(ids[0], ids[0] + len(ids))):
        return slice(ids[0], ids[0] + len(ids))
    return np.array(ids)


def _grasp_geoms(model: mujoco.MjModel, names: tuple[str, ...], prefix: str) -> tuple:
    per_model = _GRASP_GEOMS.setdefault(model, {})
    key = (prefix, *names)
    if key not in per_model:
        objects = [model.geom(g).id for g in names]
        fingers = finger_geoms(model, prefix)
        rb = model.geom_rbound
        bounded = bool(np.all(rb[objects] > 0) and all(np.all(rb[f] > 0) for f in fingers))
        # Plain Python ints and floats: the check reads a few positions per slot per tick, where
        # numpy's per-call cost on small arrays is most of the time.
        radii = [[[float(rb[g] + rb[o]) for o in objects] for g in f] for f in fingers]
        # One sphere per finger body around its origin that holds all its geoms (geom_pos is in the
        # body frame: its norm does not change with the pose): a first, cheaper lower bound.
        bodies = [model.body(prefix + b).id for b in FINGER_GEOM_BODIES]
        reach = [float(np.max(np.linalg.norm(model.geom_pos[f], axis=1) + rb[f])) for f in fingers]
        coarse = [[r + float(rb[o]) for o in objects] for r in reach]
        # How the positions are read (a slice where the ids run on, as a finger's geoms do: numpy
        # slices far cheaper than it gathers), lists of ints for the distance calls.
        reads = (_rows(objects), [_rows(f) for f in fingers])
        per_model[key] = (fingers, objects, radii, bounded, bodies, coarse, reads)
    return per_model[key]


def grasped(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    geom: str | tuple[str, ...],
    gap: float = 0.003,
    prefix: str = "",
) -> bool:
    """Both finger pads within `gap` of the object (any of its geoms): it is held between them.

    Kinematic (poses only, no contact list), so it is the same whether the state comes from the live
    step or from a recorded state put back with mj_setState + mj_forward. Runs per slot per tick:
    the exact distance (`mj_geomDistance`) is asked only for pairs whose bounding spheres (centre
    distance minus both radii, a lower bound of the gap) come within `gap`, and a finger's pairs
    are not looked at when a sphere around the whole finger is that far from every object geom;
    those pairs cannot be within `gap`, so the answer is the one all pairs would give, for a
    fraction of the calls.
    """
    names = (geom,) if isinstance(geom, str) else tuple(geom)
    fingers, objects, radii, bounded, bodies, coarse, (object_rows, finger_rows) = _grasp_geoms(
        model, names, prefix
    )
    xpos = data.geom_xpos
    if not bounded:  # a geom without a bounding sphere (a plane): every pair is asked
        return grasped_all_pairs(model, data, geom, gap, prefix)
    where = xpos[object_rows].tolist()
    origins = data.xpos
    dist = math.dist
    for finger, rows, radius, body, spheres in zip(fingers, finger_rows, radii, bodies, coarse, strict=True):
        origin = origins[body].tolist()
        near = [j for j, r in enumerate(spheres) if dist(origin, where[j]) - r < gap]
        if not near:
            return False  # the whole finger is farther than `gap` from every object geom
        at = xpos[rows].tolist()
        if not any(
            dist(at[i], where[j]) - radius[i][j] < gap and geom_gap(model, data, g, objects[j]) < gap
            for i, g in enumerate(finger)
            for j in near
        ):
            return False
    return True


def grasped_all_pairs(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    geom: str | tuple[str, ...],
    gap: float = 0.003,
    prefix: str = "",
) -> bool:
    """What `grasped` answers, by its definition: every finger has some geom within `gap` of some
    object geom, every pair's exact distance asked (the reference the tests and
    benchmarks/bench_grasp_check.py hold `grasped` to; too slow for a tick)."""
    objects = [model.geom(g).id for g in ((geom,) if isinstance(geom, str) else geom)]
    return all(
        min(geom_gap(model, data, g, o) for g in finger for o in objects) < gap
        for finger in finger_geoms(model, prefix)
    )


def sample_apart(
    rng: np.random.Generator, n: int, lo: tuple[float, float], hi: tuple[float, float], min_dist: float
) -> np.ndarray:
    """n points (x, y) uniform in the box lo..hi, pairwise at least min_dist apart (rejection)."""
    for _ in range(1000):
        pts = rng.uniform(lo, hi, size=(n, 2))
        d = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(n) * 1e9
        if d.min() >= min_dist:
            return pts
    raise RuntimeError("could not place the objects apart; the region is too small")


def on_top(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    upper: str,
    lower: str,
    dz: float,
    xy_tol: float,
    z_tol: float = 0.006,
) -> bool:
    """Body `upper` rests on `lower`: centred within xy_tol, its centre dz above (±z_tol)."""
    a, b = data.xpos[model.body(upper).id], data.xpos[model.body(lower).id]
    return bool(np.hypot(a[0] - b[0], a[1] - b[1]) < xy_tol and abs(a[2] - b[2] - dz) < z_tol)


def joint_qpos(model: mujoco.MjModel, data: mujoco.MjData, joint: str) -> float:
    return float(data.qpos[model.jnt_qposadr[model.joint(joint).id]])


def set_joint(model: mujoco.MjModel, data: mujoco.MjData, joint: str, value: float) -> None:
    data.qpos[model.jnt_qposadr[model.joint(joint).id]] = value


def inside(
    model: mujoco.MjModel, data: mujoco.MjData, obj: str, frame: str, lo: np.ndarray, hi: np.ndarray
) -> bool:
    """Body `obj`'s centre lies in the box lo..hi of body `frame`'s coordinates."""
    f = model.body(frame).id
    local = data.xmat[f].reshape(3, 3).T @ (data.xpos[model.body(obj).id] - data.xpos[f])
    return bool(np.all(local >= lo) and np.all(local <= hi))

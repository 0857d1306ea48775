"""Curriculum tasks: calibration (familiarise) and evaluation (measure) with sim-only target markers.

Every curriculum task is a Panda over an empty table with N target markers: free bodies with
visual-only geoms (no collision: contype = conaffinity = 0) held still by gravity compensation, so
the physics costs the arm alone and the targets are part of the recorded state (replay puts them
back). Three kinds of target:

- `position`: a sphere; reached when the TCP is within `POS_TOL` of its centre.
- `rotation`: a circle (flat disc); a beam (visual capsule) sticks out of the gripper along the TCP
  axis, and the target is reached when the beam passes through the circle (its perpendicular
  distance from the centre is under the circle's radius, the centre in front of the TCP).
- `pose`: a sphere with a stick showing the wanted gripper axis and a tab showing the finger
  direction; reached when the TCP is within `POS_TOL` and its orientation within `ANG_TOL`.
- `trace`: circles close together along a quarter-circle path; the beam passes through each in
  turn, tracing the path, and the attempt is also scored by how far the beam strays from the path.

The targets are taken in order: sub-goal k is "target k+1 reached" (latched, so the HUD shows the
progress and each attempt records its stage per step). Calibration tasks succeed when all are
reached. Evaluation tasks also succeed that way, but what matters is their *score*
(`score_episode`): computed from the recorded observations when the episode ends, stored in the
demo's metrics and in the operator's profile (protocol/profile.py), and used by gating.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np

from dataset.episode import xyzw_to_wxyz
from protocol import quat as quatlib
from worker import scene
from worker.tasks import StageFn, SubGoal, TaskSpec
from worker.tasks.common import free_qpos_adr, set_free_pose

Kind = Literal["position", "rotation", "pose", "trace"]
KINDS: tuple[Kind, ...] = ("position", "rotation", "pose", "trace")
BEAM_KINDS = ("rotation", "trace")
TRACE_RADIUS = 0.12  # m: a trace path is a quarter circle of this radius, low over the table

POS_TOL = 0.02  # m: a position target is reached within 2 cm
ANG_TOL = 0.15  # rad (~8.6°): a pose target's orientation tolerance
CIRCLE_RADIUS = 0.025  # m: a rotation target's circle; the beam must pass through it
CALIBRATION_DWELL_S = 0.5  # s a calibration target must be held before it counts
BEAM_LENGTH = 0.6  # m, from the TCP along its axis
# Where targets spawn (world m): inside the operator workspace, above the table.
SPAWN_LO = (-0.15, -0.22, scene.TABLE_TOP_Z + 0.08)
SPAWN_HI = (0.22, 0.22, scene.TABLE_TOP_Z + 0.35)
MIN_APART = 0.12  # m between consecutive targets: each one is a real move
HOME_TCP = np.array([0.0, 0.0, scene.TABLE_TOP_Z + 0.25])  # about where the TCP stands at home
DOWN = np.array(scene.HOME_TCP_QUAT, dtype=float)


def target_name(i: int) -> str:
    return f"target{i}"


def shown_name(i: int) -> str:
    """The visible marker of target i when targets disappear (`target_name(i)` is then its scoring twin)."""
    return f"target{i}_shown"


# ---------------------------------------------------------------- disappearing targets
# With `hide_after_s`, each target is two bodies: the scoring twin `target{i}` (invisible: geom group
# 3, transparent), which never moves, so the sub-goal checks, the `object` observation and the score
# are exactly those of a visible target; and the marker `target{i}_shown`, which the task moves onto
# its twin while it is shown and parks under the floor once hidden. When the current target became
# current is kept in the state too: two slide joints of a sim-only body `stage_clock` hold the stage
# last seen (+1; 0: none yet) and the simulation time it began. Nothing pushes on them (no gravity
# along x or y, no contact, no velocity), so they hold their values exactly, are recorded with every
# state, and a replay or a restored state hides the same markers on the same tick.
CLOCK_BODY = "stage_clock"
CLOCK_SEEN, CLOCK_START = "stage_clock_seen", "stage_clock_start"
PARKED = np.array([0.0, 0.0, -2.0])  # where a hidden marker waits: under the floor, out of every camera
HIDDEN_GROUP = 3  # geom group no camera of Cobalt renders (the default scene option shows 0..2)


def clock_update(seen: int, start: float, reached: int, now: float) -> tuple[int, float]:
    """(stage seen + 1, when it began) after a tick at sim time `now` with `reached` latched. A new
    stage starts its clock now; a lower `reached` than seen (a state restored without its stage)
    keeps the state's own record."""
    if reached + 1 > seen:
        return reached + 1, now
    return seen, start


def marker_shown(i: int, stage: int, elapsed_s: float, hide_after_s: float) -> bool:
    """Target i's marker is shown while it is still to come, or is the current target and has been
    for less than `hide_after_s`; a target once current and hidden (or reached) stays hidden."""
    return i > stage or (i == stage and elapsed_s < hide_after_s)


def _hide_markers(n: int, hide_after_s: float) -> StageFn:
    def on_stage(model: mujoco.MjModel, data: mujoco.MjData, reached: int) -> int:
        try:
            seen_adr = int(model.jnt_qposadr[model.joint(CLOCK_SEEN).id])
            start_adr = int(model.jnt_qposadr[model.joint(CLOCK_START).id])
        except KeyError:  # a model without the clock (an older recording's): nothing to hide
            return reached
        recorded = (round(float(data.qpos[seen_adr])), float(data.qpos[start_adr]))
        seen, start = clock_update(*recorded, reached, float(data.time))
        data.qpos[seen_adr], data.qpos[start_adr] = seen, start
        stage = seen - 1
        moved = False
        for i in range(n):
            twin = free_qpos_adr(model, f"{target_name(i)}_joint")
            adr = free_qpos_adr(model, f"{shown_name(i)}_joint")
            want = (
                data.qpos[twin : twin + 7]
                if marker_shown(i, stage, float(data.time) - start, hide_after_s)
                else np.r_[PARKED + np.array([0.1 * i, 0.0, 0.0]), 1.0, 0.0, 0.0, 0.0]
            )
            if not np.array_equal(data.qpos[adr : adr + 7], want):
                data.qpos[adr : adr + 7] = want
                moved = True
        if moved:  # poses for this tick's observations and frame
            mujoco.mj_kinematics(model, data)
        return stage

    return on_stage


# ---------------------------------------------------------------- errors (pure, shared by check and score)
def tcp_axis(q: np.ndarray) -> np.ndarray:
    """The TCP's approach axis (its local +z, down at home) in world coordinates, from wxyz quats (..., 4)."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=-1)


def beam_miss(ee_pos: np.ndarray, ee_quat: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """How far the beam passes from `centre` (m; inf when the centre is behind the TCP), batched."""
    axis = tcp_axis(ee_quat)
    rel = np.asarray(centre, float) - np.asarray(ee_pos, float)
    along = np.sum(rel * axis, axis=-1)
    perp = np.linalg.norm(rel - along[..., None] * axis, axis=-1)
    return np.where(along > 0, perp, np.inf)


def angle_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) between wxyz quaternions, batched (sign-invariant)."""
    dot = np.abs(
        np.sum(quatlib.normalize_batch(np.atleast_2d(a)) * quatlib.normalize_batch(np.atleast_2d(b)), -1)
    )
    out = 2 * np.arccos(np.clip(dot, 0.0, 1.0))
    return out if np.ndim(a) > 1 else out[0]


def target_error(
    kind: Kind, ee_pos: np.ndarray, ee_quat: np.ndarray, t_pos: np.ndarray, t_quat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(position error m, orientation error rad) of the TCP to a target, batched over leading axes.

    `rotation`: the beam's miss distance and 0; `position`: the distance and 0; `pose`: both."""
    if kind in BEAM_KINDS:
        miss = beam_miss(ee_pos, ee_quat, t_pos)
        return miss, np.zeros_like(miss)
    dist = np.linalg.norm(np.asarray(ee_pos, float) - np.asarray(t_pos, float), axis=-1)
    if kind == "position":
        return dist, np.zeros_like(dist)
    return dist, np.asarray(angle_error(ee_quat, t_quat))


def reached(kind: Kind, pos_err: np.ndarray, ang_err: np.ndarray) -> np.ndarray:
    tol = CIRCLE_RADIUS if kind in BEAM_KINDS else POS_TOL
    return (pos_err < tol) & (ang_err < ANG_TOL)


# ---------------------------------------------------------------- scene and reset
def _marker(spec: mujoco.MjSpec, kind: Kind, i: int, name: str = "", twin: bool = False) -> None:
    """One target: a free body, held by gravity compensation, with geoms that collide with nothing
    (`twin`: the invisible scoring twin of a disappearing target)."""
    name = name or target_name(i)
    body = spec.worldbody.add_body(name=name, pos=[0.0, 0.0, scene.TABLE_TOP_Z + 0.2 + 0.01 * i])
    body.add_freejoint(name=f"{name}_joint")
    body.gravcomp = 1.0
    hue = 0.15 + 0.7 * i / 8
    rgba = [0.1 + hue * 0.5, 0.8 - hue * 0.5, 0.2 + hue, 0.0 if twin else 0.6]
    group = HIDDEN_GROUP if twin else 0

    def geom(**kw: object) -> None:
        body.add_geom(contype=0, conaffinity=0, mass=0.001, rgba=rgba, group=group, **kw)  # type: ignore[arg-type]

    if kind in BEAM_KINDS:  # a circle facing up
        geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[CIRCLE_RADIUS, 0.002, 0])
    else:
        geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[POS_TOL * 0.6, 0, 0])
    if kind == "pose":  # the wanted TCP axis (local +z, like the TCP's) and the finger direction (local y)
        geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.003, 0.04, 0], pos=[0, 0, -0.04])
        geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.004, 0.025, 0.004], pos=[0, 0, 0])


def _clock(spec: mujoco.MjSpec) -> None:
    body = spec.worldbody.add_body(name=CLOCK_BODY, pos=[0.0, 0.0, -3.0])
    body.add_joint(name=CLOCK_SEEN, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1, 0, 0])
    body.add_joint(name=CLOCK_START, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 1, 0])
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.001, 0, 0], contype=0, conaffinity=0,
                  mass=0.001, rgba=[0, 0, 0, 0], group=HIDDEN_GROUP)  # fmt: skip


def build_spec(kind: Kind, n: int, hide: bool = False) -> mujoco.MjSpec:
    spec = scene.panda_table_spec()
    if kind in ("rotation", "pose", "trace"):  # the beam: a thin visual capsule along the TCP axis
        spec.body("panda0_link7").add_geom(
            name="beam",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[0.002, BEAM_LENGTH / 2, 0],
            pos=[0, 0, scene.TCP_OFFSET + BEAM_LENGTH / 2],
            contype=0,
            conaffinity=0,
            mass=0.0001,
            rgba=[1.0, 0.1, 0.1, 0.5],
        )
    for i in range(n):
        _marker(spec, kind, i, twin=hide)
    if hide:
        for i in range(n):
            _marker(spec, kind, i, name=shown_name(i))
        _clock(spec)
    scene.add_home_key(spec)
    return spec


def sample_targets(kind: Kind, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n target positions (n, 3), consecutive ones MIN_APART apart, and orientations (n, 4) wxyz."""
    lo, hi = np.asarray(SPAWN_LO), np.asarray(SPAWN_HI)
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    if kind == "trace":  # a quarter circle, turned at random, around a centre near the middle
        centre = rng.uniform([-0.02, -0.06], [0.08, 0.06])
        angles = rng.uniform(0, 2 * np.pi) + np.linspace(0.0, np.pi / 2, n) * rng.choice([-1.0, 1.0])
        xy = centre + TRACE_RADIUS * np.c_[np.cos(angles), np.sin(angles)]
        return np.c_[xy, np.full(n, scene.TABLE_TOP_Z + 0.04)], quats
    pos = np.zeros((n, 3))
    prev = HOME_TCP
    for i in range(n):
        for _ in range(1000):
            p = rng.uniform(lo, hi)
            if kind == "rotation":  # circles lie low: the beam reaches them from above
                p[2] = scene.TABLE_TOP_Z + rng.uniform(0.02, 0.08)
            if np.linalg.norm(p[:2] - prev[:2]) >= MIN_APART:
                break
        pos[i], prev = p, p
    if kind == "pose":  # DOWN turned about z by up to 60°, then tilted by up to 25° about a random axis
        for i in range(n):
            yaw = rng.uniform(-np.pi / 3, np.pi / 3)
            tilt_axis = rng.normal(size=3)
            tilt_axis[2] = 0.0
            tilt = quatlib.from_rotvec(tilt_axis / np.linalg.norm(tilt_axis) * rng.uniform(0.1, 0.45))
            turn = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
            quats[i] = quatlib.normalize(quatlib.mul(tilt, quatlib.mul(turn, DOWN)))
    return pos, quats


def _set_pose(model: mujoco.MjModel, data: mujoco.MjData, i: int, p: np.ndarray, q: np.ndarray) -> None:
    joint = f"{target_name(i)}_joint"
    set_free_pose(model, data, joint, p)
    adr = free_qpos_adr(model, joint)
    data.qpos[adr + 3 : adr + 7] = q


# ---------------------------------------------------------------- scoring
@dataclass(frozen=True)
class Scoring:
    """How an evaluation attempt scores (0..100), from what was recorded.

    score = 100 x completion x (0.5 + 0.3 x speed + 0.2 x accuracy), where completion is the share of
    targets reached within the time limit, speed = 1 - time used / limit, accuracy = 1 - mean
    closest position error / tolerance. A calibration task has no limit: speed counts as 1."""

    time_limit_s: float | None = None


def score_episode(
    kind: Kind, n: int, scoring: Scoring, obs: Mapping[str, np.ndarray], t: np.ndarray
) -> dict[str, float]:
    """Per-attempt metrics of a curriculum episode from its recorded observations and step times (s).

    Returns: `score` (0..100), `targets_reached` (within the limit), `completion` (0..1), `time_s`
    (to the last target, or the attempt's length when not all were reached), `accuracy_mm` (mean
    closest position error to each target while it was current), `orientation_error_deg` (pose:
    the same for orientation), `precision_mm` (mean deviation of the TCP path from the straight line
    between where each move started and its target: how directly the operator moves; position and
    pose only),
    `time_limit_s`."""
    ee_p = np.asarray(obs["robot0_eef_pos"], float)
    # Recorded quaternions are xyzw (robosuite's order, docs/data.md); the geometry here is wxyz.
    ee_q = xyzw_to_wxyz(np.asarray(obs["robot0_eef_quat"], float))
    objects = np.asarray(obs["object"], float).reshape(len(ee_p), n, 7).copy()
    objects[..., 3:] = xyzw_to_wxyz(objects[..., 3:])
    stage = np.asarray(obs["subgoal_stage"], int).reshape(-1)
    t = np.asarray(t, float) - float(t[0]) if len(t) else np.zeros(0)
    limit = scoring.time_limit_s
    tol = CIRCLE_RADIUS if kind in BEAM_KINDS else POS_TOL
    pos_errs, ang_errs, steadiness, reach_times = [], [], [], []
    for k in range(n):
        window = np.flatnonzero(stage == k)
        after = np.flatnonzero(stage > k)
        if len(after):  # the state that latched target k is the first recorded with a higher stage
            window = np.append(window, after[0])
        if not len(window):
            continue
        pe, ae = target_error(
            kind, ee_p[window], ee_q[window], objects[window, k, :3], objects[window, k, 3:]
        )
        best = int(np.argmin(np.where(np.isfinite(pe), pe, 1e9) + ae * tol / ANG_TOL))
        pos_errs.append(min(float(pe[best]), tol * 2))
        ang_errs.append(float(ae[best]))
        path = ee_p[window]
        if kind not in BEAM_KINDS:  # a beam is aimed, not moved along a line
            steadiness.append(float(np.mean(_line_distance(path, path[0], objects[window[-1], k, :3]))))
        if len(after):
            reach_times.append(float(t[after[0]]))
    in_time = [rt for rt in reach_times if limit is None or rt <= limit]
    completion = len(in_time) / n if n else 0.0
    duration = float(t[-1]) if len(t) else 0.0
    time_s = reach_times[-1] if len(reach_times) == n else duration
    speed = 1.0 if limit is None else max(0.0, 1.0 - min(time_s, limit) / limit)
    accuracy = max(0.0, 1.0 - float(np.mean(pos_errs)) / tol) if pos_errs else 0.0
    score = 100.0 * completion * (0.5 + 0.3 * speed + 0.2 * accuracy)
    extra: dict[str, float] = {}
    if kind == "trace":
        extra["path_deviation_mm"] = 1000.0 * _trace_deviation(ee_p, ee_q, objects[0, :, :3], stage, n)
    return {
        **extra,
        "score": round(score, 2),
        "targets_reached": float(len(in_time)),
        "completion": completion,
        "time_s": time_s,
        "time_limit_s": float(limit) if limit is not None else float("nan"),
        "accuracy_mm": 1000.0 * float(np.mean(pos_errs)) if pos_errs else float("nan"),
        "orientation_error_deg": float(np.degrees(np.mean(ang_errs))) if ang_errs else float("nan"),
        "precision_mm": 1000.0 * float(np.mean(steadiness)) if steadiness else float("nan"),
    }


def _trace_deviation(
    ee_p: np.ndarray, ee_q: np.ndarray, path: np.ndarray, stage: np.ndarray, n: int
) -> float:
    """Mean distance (m) of the beam's spot on the path's plane from the path (the polyline through
    the circles), from the first circle reached to the last (or the attempt's end)."""
    started = np.flatnonzero(stage >= 1)
    if not len(started) or n < 2:
        return float("nan")
    done = np.flatnonzero(stage >= n)
    steps = np.arange(started[0], (done[0] if len(done) else len(stage) - 1) + 1)
    axis = tcp_axis(ee_q[steps])
    z = path[0, 2]
    down = -axis[:, 2]
    ok = down > 1e-3  # the beam points down towards the plane
    if not np.any(ok):
        return float("nan")
    spot = ee_p[steps][ok] + axis[ok] * ((ee_p[steps][ok, 2] - z) / down[ok])[:, None]
    dists = np.min([_line_distance(spot, path[k], path[k + 1]) for k in range(n - 1)], axis=0)
    return float(np.mean(dists))


def _line_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of each point from the segment a..b."""
    ab = b - a
    denom = float(ab @ ab)
    s = np.clip((points - a) @ ab / denom, 0.0, 1.0) if denom > 0 else np.zeros(len(points))
    return np.linalg.norm(points - (a + s[:, None] * ab), axis=1)


# ---------------------------------------------------------------- the task factory
def marker_task(
    name: str,
    kind: Kind,
    n: int,
    description: str,
    time_limit_s: float | None = None,
    dwell_s: float = 0.0,
    hide_after_s: float | None = None,
) -> TaskSpec:
    """A curriculum task: `n` targets of `kind` in order; evaluation when it has a time limit. With
    `dwell_s` a target counts only once the operator has held it that long (calibration: hold, not
    brush past). With `hide_after_s` the current target's marker disappears that long after it
    became current (the operator must remember where it was); it still counts and scores as before."""
    if kind not in KINDS:
        raise ValueError(f"unknown curriculum kind {kind!r}; expected one of {KINDS}")
    scoring = Scoring(time_limit_s)

    def reset(model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
        pos, quats = sample_targets(kind, n, rng)
        for i in range(n):
            _set_pose(model, data, i, pos[i], quats[i])

    def check(i: int) -> SubGoal:
        def at_target(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
            site = model.site("ee").id
            ee_p = data.site_xpos[site]
            ee_q = np.zeros(4)
            mujoco.mju_mat2Quat(ee_q, data.site_xmat[site])
            b = model.body(target_name(i)).id
            pe, ae = target_error(kind, ee_p, ee_q, data.xpos[b], data.xquat[b])
            return bool(reached(kind, pe, ae))

        return SubGoal(f"target {i + 1} reached", at_target)

    subgoals = tuple(check(i) for i in range(n))

    def expert(**params: object):  # imported lazily: the worker needs no expert to serve the task
        from worker.experts.curriculum import CurriculumExpert

        return CurriculumExpert(kind, n, **params)  # type: ignore[arg-type]

    def score(obs: Mapping[str, np.ndarray], t: np.ndarray) -> dict[str, float]:
        return score_episode(kind, n, scoring, obs, t)

    return TaskSpec(
        name=name,
        description=description,
        build_spec=lambda: build_spec(kind, n, hide=hide_after_s is not None),
        success=subgoals[-1].check,
        success_needs_all_subgoals=True,
        reset=reset,
        objects=tuple(target_name(i) for i in range(n)),
        subgoals=subgoals,
        expert=expert,
        score=score,
        curriculum={
            "kind": kind,
            "stage": "evaluation" if time_limit_s is not None else "calibration",
            "time_limit_s": time_limit_s,
            "dwell_s": dwell_s,
            "hide_after_s": hide_after_s,
        },
        dwell_ticks=round(dwell_s * TaskSpec.hz),
        on_stage=_hide_markers(n, hide_after_s) if hide_after_s is not None else None,
    )

"""Three Piece Assembly (MimicGen): the inverted-T piece into the base's recess, then the cap onto it.

The base is fixed; the ⊥ piece is a square flange with a stem; the cap is a square collar whose hole
fits over the stem (4 mm clearance per side), so the expert has to line up position and yaw.
"""

from __future__ import annotations

import mujoco
import numpy as np

from worker import scene
from worker.tasks import SubGoal, TaskSpec
from worker.tasks.common import grasped, sample_apart, set_free_pose
from worker.tasks.objects import BLUE, BOX, DARK, FRICTION, GREEN, box

BASE = (0.08, -0.14)  # recess centre x, y
RECESS_HALF, RECESS_DEPTH = 0.04, 0.02
FLANGE_HALF, FLANGE_HH = 0.03, 0.008
STEM_HALF, STEM_HH = 0.01, 0.025
CAP_HALF, CAP_HOLE, CAP_HH = 0.03, 0.014, 0.01
PIECE_Z = FLANGE_HH  # the piece body's origin is the flange centre
T_GEOMS = ("tpiece_flange", "tpiece_stem")
CAP_GEOMS = tuple(f"cap_side{k}" for k in range(4))


def build() -> mujoco.MjSpec:
    spec = scene.panda_table_spec()
    base = spec.worldbody.add_body(name="base", pos=[BASE[0], BASE[1], scene.TABLE_TOP_Z])
    box(base, "base_floor", [0, 0, 0.004], [RECESS_HALF + 0.015, RECESS_HALF + 0.015, 0.004], DARK)
    for k, (sx, sy) in enumerate(((1, 0), (-1, 0), (0, 1), (0, -1))):
        if sx:
            pos, half = (
                [sx * (RECESS_HALF + 0.0075), 0, RECESS_DEPTH / 2],
                [0.0075, RECESS_HALF + 0.015, RECESS_DEPTH / 2],
            )
        else:
            pos, half = (
                [0, sy * (RECESS_HALF + 0.0075), RECESS_DEPTH / 2],
                [RECESS_HALF, 0.0075, RECESS_DEPTH / 2],
            )
        box(base, f"base_wall{k}", pos, half, DARK)
    t = spec.worldbody.add_body(name="tpiece", pos=[0.0, 0.1, scene.TABLE_TOP_Z + PIECE_Z])
    t.add_freejoint(name="tpiece_joint")
    common = dict(type=BOX, friction=FRICTION, condim=4, rgba=list(BLUE))
    t.add_geom(name="tpiece_flange", size=[FLANGE_HALF, FLANGE_HALF, FLANGE_HH], mass=0.05, **common)
    t.add_geom(
        name="tpiece_stem",
        pos=[0, 0, FLANGE_HH + STEM_HH],
        size=[STEM_HALF, STEM_HALF, STEM_HH],
        mass=0.02,
        **common,
    )
    cap = spec.worldbody.add_body(name="cap", pos=[-0.05, 0.15, scene.TABLE_TOP_Z + CAP_HH])
    cap.add_freejoint(name="cap_joint")
    w = (CAP_HALF - CAP_HOLE) / 2  # half-width of a side
    sides = (
        ([CAP_HOLE + w, 0, 0], [w, CAP_HALF, CAP_HH]),
        ([-CAP_HOLE - w, 0, 0], [w, CAP_HALF, CAP_HH]),
        ([0, CAP_HOLE + w, 0], [CAP_HOLE, w, CAP_HH]),
        ([0, -CAP_HOLE - w, 0], [CAP_HOLE, w, CAP_HH]),
    )
    for k, (pos, half) in enumerate(sides):
        cap.add_geom(
            name=f"cap_side{k}",
            pos=pos,
            size=half,
            mass=0.01,
            type=BOX,
            friction=FRICTION,
            condim=4,
            rgba=list(GREEN),
        )
    scene.add_home_key(spec)
    return spec


def reset(model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
    pts = sample_apart(rng, 2, (-0.1, 0.02), (0.06, 0.2), min_dist=0.1)
    set_free_pose(
        model, data, "tpiece_joint", np.array([*pts[0], scene.TABLE_TOP_Z + PIECE_Z]), rng.uniform(-0.6, 0.6)
    )
    set_free_pose(
        model, data, "cap_joint", np.array([*pts[1], scene.TABLE_TOP_Z + CAP_HH]), rng.uniform(-0.6, 0.6)
    )


def _base_floor() -> np.ndarray:
    return np.array([BASE[0], BASE[1], scene.TABLE_TOP_Z + 0.008])


def piece_in_base(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    p = data.xpos[model.body("tpiece").id] - _base_floor()
    flat = data.xmat[model.body("tpiece").id][8] > 0.99  # upright
    return bool(np.hypot(p[0], p[1]) < 0.015 and abs(p[2] - FLANGE_HH) < 0.004 and flat) and not grasped(
        model, data, T_GEOMS
    )


def cap_on(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    if not piece_in_base(model, data):
        return False
    t, c = data.xpos[model.body("tpiece").id], data.xpos[model.body("cap").id]
    rests = abs(c[2] - (t[2] + FLANGE_HH + CAP_HH)) < 0.005
    return bool(np.hypot(*(c[:2] - t[:2])) < 0.006 and rests) and not grasped(model, data, CAP_GEOMS)


def _expert(**params: object):
    from worker.experts.assembly import AssemblyExpert

    return AssemblyExpert(**params)  # type: ignore[arg-type]


TASK = TaskSpec(
    name="assembly",
    description="Three Piece Assembly: put the blue inverted-T piece into the base, then the green cap on.",
    build_spec=build,
    success=cap_on,
    reset=reset,
    objects=("tpiece", "cap"),
    subgoals=(SubGoal("T piece in the base", piece_in_base), SubGoal("cap on top", cap_on)),
    expert=_expert,
)

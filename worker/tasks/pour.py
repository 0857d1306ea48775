"""Pour: pick up the mug with the ball in it and pour the ball into the bin."""

from __future__ import annotations

import mujoco
import numpy as np

from worker import scene
from worker.tasks import SubGoal, TaskSpec
from worker.tasks.common import grasped, set_free_pose
from worker.tasks.objects import BLUE, FRICTION, SPHERE, bin_, mug

MUG_R, MUG_H = 0.03, 0.04
BALL_R = 0.011
BIN = (0.08, -0.18)  # floor centre x, y
BIN_HALF = (0.08, 0.08, 0.03)
MUG_GEOMS = tuple(f"mug_wall{k}" for k in range(10))


def build() -> mujoco.MjSpec:
    spec = scene.panda_table_spec()
    bin_(spec, "bin", BIN, BIN_HALF)
    mug(spec, "mug", [0.0, 0.12, scene.TABLE_TOP_Z + MUG_H], MUG_R, MUG_H, rgba=(0.9, 0.5, 0.2, 1.0))
    ball = spec.worldbody.add_body(name="ball", pos=[0.0, 0.12, scene.TABLE_TOP_Z + 0.005 + BALL_R])
    ball.add_freejoint(name="ball_joint")
    ball.add_geom(
        name="ball_geom",
        type=SPHERE,
        size=[BALL_R, 0, 0],
        rgba=list(BLUE),
        mass=0.01,
        friction=FRICTION,
        condim=4,
    )
    scene.add_home_key(spec)
    return spec


def reset(model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
    xy = rng.uniform((-0.08, 0.06), (0.06, 0.2))
    z = scene.TABLE_TOP_Z + MUG_H
    set_free_pose(model, data, "mug_joint", np.array([*xy, z]), rng.uniform(-np.pi, np.pi))
    set_free_pose(model, data, "ball_joint", np.array([*xy, scene.TABLE_TOP_Z + 0.006 + BALL_R]))


def held(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return grasped(model, data, MUG_GEOMS)


def mug_lifted(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    z = data.xpos[model.body("mug").id][2]
    return bool(z > scene.TABLE_TOP_Z + MUG_H + 0.03) and held(model, data)


def ball_in_bin(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    p = data.xpos[model.body("ball").id]
    dx, dy = abs(p[0] - BIN[0]), abs(p[1] - BIN[1])
    return bool(
        dx < BIN_HALF[0] - 0.005 and dy < BIN_HALF[1] - 0.005 and p[2] < scene.TABLE_TOP_Z + 2 * BIN_HALF[2]
    )


def _expert(**params: object):
    from worker.experts.pour import PourExpert

    return PourExpert(**params)  # type: ignore[arg-type]


TASK = TaskSpec(
    name="pour",
    description="Pick up the mug with the blue ball in it and pour the ball into the bin.",
    build_spec=build,
    success=ball_in_bin,
    reset=reset,
    objects=("mug", "ball"),
    subgoals=(SubGoal("mug lifted", mug_lifted), SubGoal("ball in the bin", ball_in_bin)),
    expert=_expert,
)

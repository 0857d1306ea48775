"""Stack: the red cube on the blue one, then the green cube on the red one."""

from __future__ import annotations

import mujoco
import numpy as np

from worker import scene
from worker.tasks import SubGoal, TaskSpec
from worker.tasks.common import grasped, on_top, sample_apart, set_free_pose
from worker.tasks.objects import BLUE, GREEN, RED, free_box

HALF = 0.02  # 4 cm cubes
CUBES = ("red", "blue", "green")
REGION = ((-0.1, -0.16), (0.12, 0.16))  # x, y of the cubes at reset


def build() -> mujoco.MjSpec:
    spec = scene.panda_table_spec()
    for i, (name, rgba) in enumerate(zip(CUBES, (RED, BLUE, GREEN), strict=True)):
        free_box(spec, name, [0.0, -0.1 + 0.1 * i, scene.TABLE_TOP_Z + HALF], [HALF] * 3, rgba, mass=0.08)
    scene.add_home_key(spec)
    return spec


def reset(model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
    """Three cubes at least 9 cm apart in the region, each turned about z."""
    pts = sample_apart(rng, 3, *REGION, min_dist=0.09)
    for name, (x, y) in zip(CUBES, pts, strict=True):
        set_free_pose(
            model, data, f"{name}_joint", np.array([x, y, scene.TABLE_TOP_Z + HALF]), rng.uniform(-0.7, 0.7)
        )


def _resting(model: mujoco.MjModel, data: mujoco.MjData, cube: str) -> bool:
    return not grasped(model, data, f"{cube}_geom")


def red_on_blue(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return on_top(model, data, "red", "blue", 2 * HALF, HALF) and _resting(model, data, "red")


def green_on_red(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return (
        red_on_blue(model, data)
        and on_top(model, data, "green", "red", 2 * HALF, HALF)
        and _resting(model, data, "green")
    )


def _expert(**params: object):
    from worker.experts.stack import StackExpert

    return StackExpert(**params)  # type: ignore[arg-type]


TASK = TaskSpec(
    name="stack",
    description="Stack the red cube on the blue one, then the green cube on the red one.",
    build_spec=build,
    success=green_on_red,
    reset=reset,
    objects=CUBES,
    subgoals=(SubGoal("red on blue", red_on_blue), SubGoal("green on red", green_on_red)),
    expert=_expert,
)

"""Mug Cleanup (MimicGen): open the drawer, put the mug in, close the drawer."""

from __future__ import annotations

import mujoco
import numpy as np

from worker import scene
from worker.tasks import SubGoal, TaskSpec
from worker.tasks.common import grasped, inside, joint_qpos, set_free_pose
from worker.tasks.objects import cabinet, mug

CAB_FRONT_X, CAB_Y = 0.08, -0.2
INNER = (0.09, 0.10, 0.045)
MUG_R, MUG_H = 0.03, 0.035  # radius, half-height
OPENED, CLOSED = 0.11, 0.01  # slide (m) that counts as open / closed
MUG_GEOMS = tuple(f"mug_wall{k}" for k in range(10))


def build() -> mujoco.MjSpec:
    spec = scene.panda_table_spec()
    cabinet(spec, "cabinet", CAB_FRONT_X, CAB_Y, INNER, drawers=1)
    mug(spec, "mug", [0.0, 0.12, scene.TABLE_TOP_Z + MUG_H], MUG_R, MUG_H)
    scene.add_home_key(spec)
    return spec


def reset(model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
    xy = rng.uniform((-0.08, 0.06), (0.06, 0.2))
    set_free_pose(
        model, data, "mug_joint", np.array([*xy, scene.TABLE_TOP_Z + MUG_H]), rng.uniform(-np.pi, np.pi)
    )


def slide(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    return joint_qpos(model, data, "cabinet_slide")


def drawer_open(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return slide(model, data) > OPENED


def held(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return grasped(model, data, MUG_GEOMS)


_LO = np.array([-INNER[0], -INNER[1], -INNER[2]])
_HI = np.array([INNER[0], INNER[1], INNER[2]])


def mug_in_drawer(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return inside(model, data, "mug", "cabinet_drawer", _LO, _HI) and not held(model, data)


def closed_with_mug(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return slide(model, data) < CLOSED and mug_in_drawer(model, data)


def closed_x() -> float:
    """World x of the drawer body when the drawer is closed."""
    return CAB_FRONT_X + INNER[0] + 0.01


def _expert(**params: object):
    from worker.experts.drawers import MugCleanupExpert

    return MugCleanupExpert(**params)  # type: ignore[arg-type]


TASK = TaskSpec(
    name="mug_cleanup",
    description="Open the drawer, put the mug in, and close the drawer.",
    build_spec=build,
    success=closed_with_mug,
    reset=reset,
    objects=("mug", "cabinet_drawer"),
    subgoals=(
        SubGoal("drawer open", drawer_open),
        SubGoal("mug in the drawer", mug_in_drawer),
        SubGoal("drawer closed", closed_with_mug),
    ),
    expert=_expert,
)

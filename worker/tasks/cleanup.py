"""Cleanup: put the banana (an elongated yellow bar) into the open top drawer of the cabinet."""

from __future__ import annotations

import mujoco
import numpy as np

from worker import scene
from worker.tasks import SubGoal, TaskSpec
from worker.tasks.common import grasped, inside, set_free_pose, set_joint
from worker.tasks.objects import YELLOW, cabinet, free_box

CAB_FRONT_X, CAB_Y = 0.10, -0.24
INNER = (0.09, 0.10, 0.04)  # top drawer's inner half-size
BANANA = (0.06, 0.0125, 0.0125)  # half-size: 12 x 2.5 x 2.5 cm
OPEN = (0.14, 0.16)  # the drawer starts open this far (m)


def build() -> mujoco.MjSpec:
    spec = scene.panda_table_spec()
    cabinet(spec, "cabinet", CAB_FRONT_X, CAB_Y, INNER, drawers=2)
    free_box(spec, "banana", [0.0, 0.15, scene.TABLE_TOP_Z + BANANA[2]], BANANA, YELLOW, mass=0.08)
    scene.add_home_key(spec)
    return spec


def reset(model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
    set_joint(model, data, "cabinet_slide", rng.uniform(*OPEN))
    xy = rng.uniform((-0.06, 0.08), (0.08, 0.2))
    set_free_pose(
        model, data, "banana_joint", np.array([*xy, scene.TABLE_TOP_Z + BANANA[2]]), rng.uniform(-1.2, 1.2)
    )


_LO = np.array([-INNER[0], -INNER[1], -INNER[2]])
_HI = np.array([INNER[0], INNER[1], INNER[2]])


def in_drawer(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return inside(model, data, "banana", "cabinet_drawer", _LO, _HI) and not _held(model, data)


def _held(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return grasped(model, data, "banana_geom")


def _expert(**params: object):
    from worker.experts.drawers import CleanupExpert

    return CleanupExpert(**params)  # type: ignore[arg-type]


TASK = TaskSpec(
    name="cleanup",
    description="Put the banana (the yellow bar) into the open top drawer.",
    build_spec=build,
    success=in_drawer,
    reset=reset,
    objects=("banana", "cabinet_drawer"),
    subgoals=(SubGoal("banana grasped", _held), SubGoal("banana in the drawer", in_drawer)),
    expert=_expert,
)


def cabinet_top_z() -> float:
    """World z of the cabinet's top board (what a carried object must clear)."""
    return scene.TABLE_TOP_Z + 2 * 2 * (INNER[2] + 0.01) + 0.01

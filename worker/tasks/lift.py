"""Lift: pick up the red cube and lift it 4 cm off the table (robomimic's Lift, one Panda)."""

from __future__ import annotations

import mujoco
import numpy as np

from worker import scene
from worker.tasks import SubGoal, TaskSpec
from worker.tasks.common import free_qpos_adr, grasped

LIFT_HEIGHT = 0.04  # success: cube at least this far above its rest height
LIFT_XY_NOISE = 0.03  # reset: cube position uniform in +-3 cm (x, y), yaw uniform


def lift_reset(model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
    """Shift the cube a little in x/y and turn it about z, from its keyframe pose."""
    adr = free_qpos_adr(model, "cube_joint")
    data.qpos[adr : adr + 2] = np.asarray(scene.CUBE_POS[:2]) + rng.uniform(-LIFT_XY_NOISE, LIFT_XY_NOISE, 2)
    data.qpos[adr + 2] = scene.CUBE_POS[2]
    yaw = rng.uniform(-np.pi / 4, np.pi / 4)
    data.qpos[adr + 3 : adr + 7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))


def lift_success(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    adr = free_qpos_adr(model, "cube_joint")
    return bool(data.qpos[adr + 2] >= model.qpos0[adr + 2] + LIFT_HEIGHT)


def _grasped(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return grasped(model, data, "cube_geom")


def _expert(**params: object):  # imported lazily: the worker needs no expert to serve the task
    from worker.experts.lift import LiftExpert

    return LiftExpert(**params)  # type: ignore[arg-type]


TASK = TaskSpec(
    name="lift",
    description="Pick up the red cube and lift it at least 4 cm off the table.",
    build_spec=scene.lift_spec,
    success=lift_success,
    reset=lift_reset,
    objects=("cube",),
    subgoals=(SubGoal("cube grasped", _grasped), SubGoal("cube lifted 4 cm", lift_success)),
    timestep_reason=(
        "2 ms x 25 (robosuite's, robomimic's Lift data) stays the default. Measured with the scripted "
        "expert, 20 seeds each (docs/benchmarks.md, bench_timestep): 2, 5 and 10 ms all grasp and "
        "lift 20/20 and replay exactly, at 0.35 / 0.19 / 0.11 ms per slot per tick; 10 ms x 5 "
        "(Isaac Lab's teleoperation setting) is the recommended pool setting where cost matters "
        "(COBALT_PHYSICS_TIMESTEP=0.01), until human demos at 10 ms are compared"
    ),
    expert=_expert,
)

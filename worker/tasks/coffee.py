"""Coffee (MimicGen): put the pod into the machine's holder and close the hinged lid."""

from __future__ import annotations

import mujoco
import numpy as np

from worker import scene
from worker.tasks import SubGoal, TaskSpec
from worker.tasks.common import grasped, joint_qpos, set_free_pose, set_joint
from worker.tasks.objects import CYL, DARK, FRICTION, GREY, RED, box, ring

MACHINE = (0.05, -0.12)  # x, y of the holder's axis
BASE_H = 0.10  # the base's height: the holder's floor
HOLDER_R, HOLDER_HH = 0.026, 0.0175  # inner radius, wall half-height
HINGE_DX = 0.045  # the lid's hinge, behind the holder (+x)
LID_L = 0.09
LID_OPEN = 1.85  # rad at reset (leaning back, past upright)
POD_R, POD_HH = 0.018, 0.015
CLOSED = 0.12  # rad: the lid counts as closed


def build() -> mujoco.MjSpec:
    spec = scene.panda_table_spec()
    m = spec.worldbody.add_body(name="machine", pos=[MACHINE[0], MACHINE[1], scene.TABLE_TOP_Z])
    box(m, "machine_base", [0.0, 0.0, BASE_H / 2], [0.06, 0.06, BASE_H / 2], DARK)
    ring(m, "holder_wall", [0.0, 0.0, BASE_H + HOLDER_HH], HOLDER_R, HOLDER_HH, GREY)
    rim = BASE_H + 2 * HOLDER_HH
    lid = m.add_body(name="lid", pos=[HINGE_DX, 0.0, rim + 0.004])
    lid.add_joint(
        name="lid_hinge",
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=[0, 1, 0],
        range=[0, 1.9],
        damping=0.002,
        armature=0.0005,
    )
    box(lid, "lid_plate", [-LID_L / 2, 0.0, 0.0], [LID_L / 2, 0.035, 0.003], GREY, mass=0.03)
    box(lid, "lid_knuckle", [0.0, 0.0, 0.0], [0.006, 0.035, 0.006], DARK, mass=0.005)
    pod = spec.worldbody.add_body(name="pod", pos=[-0.05, 0.12, scene.TABLE_TOP_Z + POD_HH])
    pod.add_freejoint(name="pod_joint")
    pod.add_geom(
        name="pod_geom",
        type=CYL,
        size=[POD_R, POD_HH, 0],
        rgba=list(RED),
        mass=0.03,
        friction=FRICTION,
        condim=4,
    )
    scene.add_home_key(spec)
    return spec


def reset(model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
    set_joint(model, data, "lid_hinge", LID_OPEN)
    xy = rng.uniform((-0.1, 0.06), (0.02, 0.2))
    set_free_pose(model, data, "pod_joint", np.array([*xy, scene.TABLE_TOP_Z + POD_HH]), 0.0)


def holder_floor() -> np.ndarray:
    return np.array([MACHINE[0], MACHINE[1], scene.TABLE_TOP_Z + BASE_H])


def hinge_pos() -> np.ndarray:
    return holder_floor() + np.array([HINGE_DX, 0.0, 2 * HOLDER_HH + 0.004])


def pod_in_holder(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    p = data.xpos[model.body("pod").id] - holder_floor()
    return bool(np.hypot(p[0], p[1]) < 0.012 and 0.0 < p[2] < POD_HH + 0.01) and not grasped(
        model, data, "pod_geom"
    )


def lid_closed(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return joint_qpos(model, data, "lid_hinge") < CLOSED and pod_in_holder(model, data)


def _expert(**params: object):
    from worker.experts.coffee import CoffeeExpert

    return CoffeeExpert(**params)  # type: ignore[arg-type]


TASK = TaskSpec(
    name="coffee",
    description="Put the red pod into the coffee machine's holder and close the hinged lid.",
    build_spec=build,
    success=lid_closed,
    reset=reset,
    objects=("pod", "lid"),
    subgoals=(SubGoal("pod in the holder", pod_in_holder), SubGoal("lid closed", lid_closed)),
    expert=_expert,
)

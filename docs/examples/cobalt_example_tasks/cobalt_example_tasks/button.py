"""Button: press the green button (a real slide joint) down into its housing."""

import mujoco
import numpy as np

from worker import scene
from worker.experts.base import DOWN, ExpertParams, Phase, ScriptedExpert
from worker.tasks import SubGoal, TaskSpec
from worker.tasks.common import joint_qpos, set_joint
from worker.tasks.objects import GREEN, GREY, box

HOUSING_Z = 0.03  # housing height; the button's cap sits 1 cm above it


def build() -> mujoco.MjSpec:
    spec = scene.panda_table_spec()  # the Panda on its table, front and wrist cameras
    housing = spec.worldbody.add_body(name="housing", pos=[0.05, 0.0, scene.TABLE_TOP_Z])
    box(housing, "housing_box", [0, 0, HOUSING_Z / 2], [0.04, 0.04, HOUSING_Z / 2], GREY)
    button = housing.add_body(name="button", pos=[0, 0, HOUSING_Z + 0.01])
    button.add_joint(
        name="button_slide",
        type=mujoco.mjtJoint.mjJNT_SLIDE,
        axis=[0, 0, 1],
        range=[-0.012, 0],
        stiffness=20,
        damping=1,
    )
    box(button, "button_cap", [0, 0, 0], [0.02, 0.02, 0.008], GREEN, mass=0.02)
    scene.add_home_key(spec)  # keyframe `home`: arm ready, objects where they were built
    return spec


def reset(model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
    set_joint(model, data, "button_slide", 0.0)  # always up; the robot's start is the keyframe


def above(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    ee = data.site_xpos[model.site("ee").id]
    return bool(np.hypot(*(ee[:2] - data.xpos[model.body("button").id][:2])) < 0.01)


def pressed(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return joint_qpos(model, data, "button_slide") < -0.008


class ButtonExpert(ScriptedExpert):
    def __init__(self, **params: float) -> None:
        super().__init__(ExpertParams(**params))  # seed, noise, hesitation, speed, ...

    def phases(self):
        over, press = np.array([0, 0, 0.1]), np.array([0, 0, 0.026])  # fingertips end 3.5 cm below the TCP
        return [
            Phase("over the button", lambda o: (o.pos("button") + over, DOWN), closed=True),
            Phase(
                "press",
                lambda o: (o.pos("button") + press, DOWN),
                closed=True,
                settle=5,
                until=lambda o: o.success,
            ),
        ]


TASK = TaskSpec(
    name="button",
    description="Press the green button down.",
    build_spec=build,
    success=pressed,
    reset=reset,
    objects=("button",),
    subgoals=(SubGoal("over the button", above), SubGoal("button pressed", pressed)),
    expert=lambda **params: ButtonExpert(**params),
)

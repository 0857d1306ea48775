"""Two Arm Lift: a pot with two handles, lifted level by both arms (robosuite's TwoArmLift).

The pot stands between the two Pandas with a U-shaped handle on each side (right arm's at -y, left
arm's at +y). One arm alone cannot lift it level: it tilts about the held handle. Success: the pot
at least 10 cm above its rest height and tilted less than 30° (robosuite's thresholds).
"""

from __future__ import annotations

import mujoco
import numpy as np

from worker import scene
from worker.tasks import SubGoal, TaskSpec
from worker.tasks.common import free_qpos_adr, set_free_pose
from worker.tasks.objects import BOX, CYL, FRICTION, GREY, RED
from worker.tasks.two_arm import ARMS, TWO_ARM, held_by

POT_HALF = (0.07, 0.07, 0.05)  # the pot's body (half sizes)
HANDLE_Y = 0.125  # handle bar centre from the pot centre along y
HANDLE_HALF = (0.05, 0.011, 0.011)  # the round bar along x (half length, radius): fingers close along y
HANDLE_Z = 0.035  # handle height above the pot centre
POT_POS = (0.0, 0.0, scene.TABLE_TOP_Z + POT_HALF[2])
LIFT_HEIGHT = 0.10
MAX_TILT = np.deg2rad(30.0)
XY_NOISE = 0.03
YAW_NOISE = 0.2
HANDLES = ("pot_handle_right", "pot_handle_left")


def build() -> mujoco.MjSpec:
    spec = scene.two_panda_spec()
    pot = spec.worldbody.add_body(name="pot", pos=list(POT_POS))
    pot.add_freejoint(name="pot_joint")
    hx, hy, hz = POT_HALF
    kw = dict(type=BOX, friction=FRICTION, condim=4)
    pot.add_geom(name="pot_body", size=[hx, hy, hz], rgba=list(GREY), mass=0.4, **kw)
    for side, name in zip((-1, 1), HANDLES, strict=True):
        y = side * HANDLE_Y
        # A round bar along x: held by one arm, the pot swings about it (a line contact resists no
        # roll), so only two hands lift it level.
        pot.add_geom(
            name=name,
            type=CYL,
            pos=[0, y, HANDLE_Z],
            quat=[np.sqrt(0.5), 0.0, np.sqrt(0.5), 0.0],
            size=[HANDLE_HALF[1], HANDLE_HALF[0], 0.0],
            rgba=list(RED),
            mass=0.02,
            friction=FRICTION,
            condim=4,
        )
        # struts at the bar's ends, clear of the fingers in the middle
        strut_half = [0.006, (HANDLE_Y - hy) / 2, 0.008]
        for sx in (-1, 1):
            pot.add_geom(
                name=f"{name}_strut{sx}",
                pos=[sx * (HANDLE_HALF[0] - 0.006), side * (hy + strut_half[1]), HANDLE_Z],
                size=strut_half,
                rgba=list(RED),
                mass=0.01,
                **kw,
            )
    scene.add_home_key_arms(spec, len(ARMS))
    return spec


def reset(model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
    """The pot shifted by up to 3 cm in x/y and turned by up to 0.2 rad about z."""
    pos = np.asarray(POT_POS) + np.array([*rng.uniform(-XY_NOISE, XY_NOISE, 2), 0.0])
    set_free_pose(model, data, "pot_joint", pos, rng.uniform(-YAW_NOISE, YAW_NOISE))


def tilt(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    """Angle (rad) between the pot's up axis and world up."""
    z = data.xmat[model.body("pot").id].reshape(3, 3)[2, 2]
    return float(np.arccos(np.clip(z, -1.0, 1.0)))


def right_grasped(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return held_by(model, data, HANDLES[0], 0)


def left_grasped(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return held_by(model, data, HANDLES[1], 1)


def lifted_level(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    adr = free_qpos_adr(model, "pot_joint")
    return bool(data.qpos[adr + 2] >= POT_POS[2] + LIFT_HEIGHT and tilt(model, data) < MAX_TILT)


def _expert(**params: object):
    from worker.experts.two_arm import TwoArmLiftExpert

    return TwoArmLiftExpert(**params)  # type: ignore[arg-type]


TASK = TaskSpec(
    name="two_arm_lift",
    description="With both arms, grasp the pot's two handles and lift it 10 cm, level (tilt < 30°).",
    build_spec=build,
    success=lifted_level,
    reset=reset,
    objects=("pot",),
    subgoals=(
        SubGoal("right handle grasped", right_grasped),
        SubGoal("left handle grasped", left_grasped),
        SubGoal("pot lifted 10 cm, level", lifted_level),
    ),
    expert=_expert,
    **TWO_ARM,
)

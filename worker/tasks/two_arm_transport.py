"""Two Arm Transport: the right arm takes a bar from its bin and hands it to the left arm, which puts
it in its own bin (robosuite's TwoArmTransport, reduced to the handover it is about).

The bar (18 cm along y) lies in the right arm's bin; neither arm's workspace spans both bins, so the
bar must change hands over the middle of the table: the right arm holds one end, the left arm
takes the other. Success: the bar inside the left bin, released by both arms.
"""

from __future__ import annotations

import mujoco
import numpy as np

from worker import scene
from worker.tasks import SubGoal, TaskSpec
from worker.tasks.common import body_pos, inside, set_free_pose
from worker.tasks.objects import BLUE, GREY, bin_, free_box
from worker.tasks.two_arm import ARMS, TWO_ARM, held_by

BAR_HALF = (0.015, 0.09, 0.02)
BIN_HALF = (0.09, 0.14, 0.03)
BIN_X = 0.05
BIN_Y = 0.36  # the right bin at -y, the left one at +y: 48 cm apart, each beyond the other arm's reach
TABLE = scene.TABLE_TOP_Z
BAR_Z = TABLE + 0.005 + BAR_HALF[2]
XY_NOISE = 0.02
PICKED_Z = TABLE + 0.10  # the bar's centre this high: taken out of the right bin
_IN_LO = np.array([-BIN_HALF[0], -BIN_HALF[1], 0.0])
_IN_HI = np.array([BIN_HALF[0], BIN_HALF[1], 2 * BIN_HALF[2]])


def build() -> mujoco.MjSpec:
    spec = scene.two_panda_spec()
    bin_(spec, "bin_right", (BIN_X, -BIN_Y), BIN_HALF, GREY)
    bin_(spec, "bin_left", (BIN_X, BIN_Y), BIN_HALF, GREY)
    bar = free_box(spec, "bar", [BIN_X, -BIN_Y, BAR_Z], BAR_HALF, BLUE, mass=0.05)
    # Torsional friction: held by one end, the bar does not swing about the fingers' axis.
    bar.geoms[0].friction = [1.2, 0.05, 0.0001]
    scene.add_home_key_arms(spec, len(ARMS))
    return spec


def reset(model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
    """The bar in the right bin, shifted by up to 2 cm and turned by up to 0.15 rad."""
    xy = np.array([BIN_X, -BIN_Y]) + rng.uniform(-XY_NOISE, XY_NOISE, 2)
    set_free_pose(model, data, "bar_joint", np.array([*xy, BAR_Z]), rng.uniform(-0.15, 0.15))


def _right_holds(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return held_by(model, data, "bar_geom", 0)


def _left_holds(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return held_by(model, data, "bar_geom", 1)


def picked(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    """The right arm holds the bar above its bin's rim."""
    return _right_holds(model, data) and bool(body_pos(model, data, "bar")[2] > PICKED_Z)


def handed_over(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    """The left arm holds the bar and the right one has let go."""
    return _left_holds(model, data) and not _right_holds(model, data)


def in_left_bin(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return (
        inside(model, data, "bar", "bin_left", _IN_LO, _IN_HI)
        and not _left_holds(model, data)
        and not _right_holds(model, data)
    )


def _expert(**params: object):
    from worker.experts.two_arm import TwoArmTransportExpert

    return TwoArmTransportExpert(**params)  # type: ignore[arg-type]


TASK = TaskSpec(
    name="two_arm_transport",
    description="Take the blue bar out of the right bin with the right arm, hand it to the left arm, "
    "and put it in the left bin.",
    build_spec=build,
    success=in_left_bin,
    reset=reset,
    objects=("bar",),
    subgoals=(
        SubGoal("bar picked by the right arm", picked),
        SubGoal("bar handed to the left arm", handed_over),
        SubGoal("bar in the left bin", in_left_bin),
    ),
    success_needs_all_subgoals=True,  # a bar in the left bin that never changed hands is no transport
    expert=_expert,
    **TWO_ARM,
)

"""Kitchen: bread into the pot, pot on the stove, switch on; then the pot to the green mat, switch off.

Built from MjSpec primitives (the pot is a ring of wall segments, the switch a lever on a real hinge
joint). gymnasium-robotics' kitchen_franka assets (Apache-2.0, Google LLC) were checked and are not
used: its fixed kitchen does not fit the table-top scene every other task shares.
"""

from __future__ import annotations

import mujoco
import numpy as np

from worker import scene
from worker.tasks import SubGoal, TaskSpec
from worker.tasks.common import grasped, joint_qpos, sample_apart, set_free_pose, set_joint
from worker.tasks.objects import BOX, DARK, GREEN, RED, WOOD, box, free_box, mug

STOVE = (0.1, -0.14)
MAT = (0.1, 0.16)
REGION_HALF = 0.06
SWITCH = (-0.12, -0.26)  # the lever's hinge x, y
SWITCH_BASE_H = 0.04
LEVER_L = 0.08
POT_R, POT_H = 0.033, 0.035
BREAD = (0.018, 0.014, 0.012)
ON, OFF = 0.25, -0.25  # lever angle (rad) beyond which the switch is on / off
POT_GEOMS = tuple(f"pot_wall{k}" for k in range(12))


def build() -> mujoco.MjSpec:
    spec = scene.panda_table_spec()
    w = spec.worldbody
    for name, (x, y), rgba in (("stove", STOVE, DARK), ("mat", MAT, GREEN)):
        w.add_geom(
            name=name,
            type=BOX,
            pos=[x, y, scene.TABLE_TOP_Z + 0.001],
            size=[REGION_HALF, REGION_HALF, 0.001],
            rgba=list(rgba),
            contype=0,
            conaffinity=0,
        )
    w.add_geom(
        name="burner",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        pos=[STOVE[0], STOVE[1], scene.TABLE_TOP_Z + 0.0025],
        size=[0.04, 0.0005, 0],
        rgba=[0.5, 0.1, 0.05, 1],
        contype=0,
        conaffinity=0,
    )
    sw = w.add_body(name="switch", pos=[SWITCH[0], SWITCH[1], scene.TABLE_TOP_Z])
    box(sw, "switch_base", [0, 0, SWITCH_BASE_H / 2], [0.03, 0.03, SWITCH_BASE_H / 2], WOOD)
    lever = sw.add_body(name="lever", pos=[0, 0, SWITCH_BASE_H])
    lever.add_joint(
        name="lever_hinge",
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=[0, 1, 0],
        range=[-0.5, 0.5],
        damping=0.05,
        frictionloss=0.05,
        armature=0.001,
    )
    # the arm starts 1 cm above the pivot, so it never touches the base it stands on
    box(lever, "lever_arm", [0, 0, 0.01 + LEVER_L / 2], [0.006, 0.012, LEVER_L / 2], RED, mass=0.02)
    lever.add_geom(
        name="lever_pivot",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        pos=[0, 0, 0.005],
        size=[0.006, 0.014, 0],
        euler=[1.5708, 0, 0],
        rgba=list(DARK),
        contype=0,
        conaffinity=0,
        mass=0.001,
    )
    mug(
        spec,
        "pot",
        [0.0, 0.0, scene.TABLE_TOP_Z + POT_H],
        POT_R,
        POT_H,
        rgba=(0.6, 0.6, 0.65, 1),
        segments=12,
    )
    free_box(spec, "bread", [-0.05, 0.15, scene.TABLE_TOP_Z + BREAD[2]], BREAD, (0.8, 0.6, 0.3, 1), mass=0.02)
    scene.add_home_key(spec)
    return spec


def reset(model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
    set_joint(model, data, "lever_hinge", -0.45)
    pts = sample_apart(rng, 2, (-0.1, -0.04), (0.0, 0.2), min_dist=0.1)
    set_free_pose(
        model, data, "pot_joint", np.array([*pts[0], scene.TABLE_TOP_Z + POT_H]), rng.uniform(-np.pi, np.pi)
    )
    set_free_pose(
        model, data, "bread_joint", np.array([*pts[1], scene.TABLE_TOP_Z + BREAD[2]]), rng.uniform(-1, 1)
    )


def _pos(model: mujoco.MjModel, data: mujoco.MjData, body: str) -> np.ndarray:
    return data.xpos[model.body(body).id]


def bread_in_pot(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    b, p = _pos(model, data, "bread"), _pos(model, data, "pot")
    return bool(
        np.hypot(*(b[:2] - p[:2])) < POT_R - 0.005 and p[2] - POT_H < b[2] < p[2] + POT_H
    ) and not grasped(model, data, "bread_geom")


def _pot_on(model: mujoco.MjModel, data: mujoco.MjData, region: tuple[float, float]) -> bool:
    p = _pos(model, data, "pot")
    return bool(
        abs(p[0] - region[0]) < REGION_HALF
        and abs(p[1] - region[1]) < REGION_HALF
        and p[2] < scene.TABLE_TOP_Z + POT_H + 0.005
        and not grasped(model, data, POT_GEOMS)
    )


def pot_on_stove(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return _pot_on(model, data, STOVE) and bread_in_pot(model, data)


def stove_on(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return joint_qpos(model, data, "lever_hinge") > ON and pot_on_stove(model, data)


def pot_on_mat(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return _pot_on(model, data, MAT) and bread_in_pot(model, data)


def switched_off(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return joint_qpos(model, data, "lever_hinge") < OFF and pot_on_mat(model, data)


def _expert(**params: object):
    from worker.experts.kitchen import KitchenExpert

    return KitchenExpert(**params)  # type: ignore[arg-type]


TASK = TaskSpec(
    name="kitchen",
    description="Bread into the pot, pot on the stove, switch on; then the pot to the green mat, switch off.",
    build_spec=build,
    success=switched_off,
    reset=reset,
    objects=("pot", "bread", "lever"),
    subgoals=(
        SubGoal("bread in the pot", bread_in_pot),
        SubGoal("pot on the stove", pot_on_stove),
        SubGoal("stove on", stove_on),
        SubGoal("pot on the green mat", pot_on_mat),
        SubGoal("stove off", switched_off),
    ),
    expert=_expert,
    success_needs_all_subgoals=True,
)

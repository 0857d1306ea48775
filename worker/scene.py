"""MuJoCo scene construction for the table-top tasks (Panda on a table, objects in front of it).

The Panda include files come from gymnasium-robotics (see `worker.assets`); we wrap them in a small
MJCF string and finish the model with `mujoco.MjSpec`, so tasks can add objects with a few calls.
Choices that matter for the platform:

- no `njmax`/`nconmax`: MuJoCo 4 then sizes the per-MjData arena itself (~14 MB virtual, <1 MB
  resident) instead of reserving a huge arena for each of the N slots;
- gravity compensation on the robot bodies, so the joint position servos track IK targets without
  sagging;
- warm-starting of the constraint solver is disabled, so the next step depends only on the
  physics state (`mjSTATE_FULLPHYSICS`) and the controls: a recorded state replays exactly;
- the visual meshes are the shipped decimated set (`worker.meshes`, ~12k instead of ~134k faces)
  when present: 3-4x cheaper CPU rendering; visual geoms have contype 0 and mass 0, so physics is
  the same either way.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from worker.assets import PandaAssets, find_panda
from worker.meshes import lowpoly_path

TIMESTEP = 0.002
TABLE_TOP_Z = 0.8
ROBOT_BASE_POS = (-0.5, 0.0, TABLE_TOP_Z)
CUBE_HALF = 0.025
CUBE_POS = (0.0, 0.0, TABLE_TOP_Z + CUBE_HALF)
# TCP (site `ee`) offset along the link7 z axis: the middle of the finger pads (the pads span
# 0.200..0.253 m; the fingertips end ~0.26 m, i.e. 3.5 cm below the TCP).
TCP_OFFSET = 0.225
FINGER_OPEN = 0.04  # each finger slide joint travels 0..0.04 m (0 = closed)

ARM_JOINTS = tuple(f"robot:panda0_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("robot:panda0_finger_joint1", "robot:panda0_finger_joint2")
ARM_ACTUATORS = tuple(f"panda0_joint{i}" for i in range(1, 8))
FINGER_ACTUATORS = ("r_gripper_finger_joint", "l_gripper_finger_joint")
ROBOT_BODIES = (
    *(f"panda0_link{i}" for i in range(8)),
    "panda0_leftfinger",
    "panda0_rightfinger",
)
# Ready pose: TCP ~0.45 m in front of the base, 0.25 m above the table, fingers pointing down
# (site `ee` has world orientation quat (0, 1, 0, 0): z down, fingers sliding along world y).
HOME_ARM_QPOS = (0.0, -0.1848, 0.0, -2.4967, 0.0, 0.7419, 0.0)
HOME_TCP_QUAT = (0.0, 1.0, 0.0, 0.0)


@dataclass(frozen=True)
class SceneOptions:
    timestep: float = TIMESTEP
    disable_warmstart: bool = True
    lowpoly_visuals: bool = True


def _panda_xml(assets: PandaAssets) -> str:
    return f"""<mujoco model="cobalt_panda_table">
  <include file="{assets.assets}"/>
  <option timestep="{TIMESTEP}" cone="elliptic" impratio="10"/>
  <visual><quality offsamples="0"/><global offwidth="640" offheight="480"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".25 .3 .35" rgb2=".15 .2 .25"
             width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="4 4" texuniform="true"/>
    <material name="table" rgba=".55 .45 .35 1"/>
  </asset>
  <worldbody>
    <light name="key" pos="0.5 -0.5 2.5" dir="-0.2 0.2 -1" directional="true" diffuse=".8 .8 .8"/>
    <light name="fill" pos="-0.5 0.5 2.5" dir="0.2 -0.2 -1" directional="true" diffuse=".3 .3 .3"/>
    <geom name="floor" type="plane" size="3 3 0.1" material="floor"/>
    <body name="table" pos="-0.15 0 {TABLE_TOP_Z / 2}">
      <geom name="table_top" type="box" size="0.6 0.6 {TABLE_TOP_Z / 2}" material="table"
            friction="1 0.005 0.0001"/>
    </body>
    <camera name="front" pos="0.75 0 1.25" xyaxes="0 1 0 -0.5 0 1" fovy="45"/>
    <camera name="top" pos="0 0 2.0" xyaxes="0 -1 0 1 0 0" fovy="45"/>
    <body name="robot_base" pos="{ROBOT_BASE_POS[0]} {ROBOT_BASE_POS[1]} {ROBOT_BASE_POS[2]}">
      <include file="{assets.chain}"/>
    </body>
  </worldbody>
  <include file="{assets.actuator}"/>
</mujoco>"""


def panda_table_spec(assets: PandaAssets | None = None, options: SceneOptions | None = None) -> mujoco.MjSpec:
    """The Panda on a table with floor, lights and cameras, but no task objects and no keyframe."""
    assets = assets or find_panda()
    options = options or SceneOptions()
    spec = mujoco.MjSpec.from_string(_panda_xml(assets))
    # The parser resolves mesh files against the include file's folder and drops the meshdir.
    for mesh in spec.meshes:
        rel = Path(mesh.file).relative_to(assets.root) if Path(mesh.file).is_absolute() else Path(mesh.file)
        mesh.file = str(assets.meshdir / rel)
        lowpoly = lowpoly_path(Path(mesh.file).name) if options.lowpoly_visuals else None
        if lowpoly is not None and Path(mesh.file).parent.name == "visual":
            mesh.file = str(lowpoly)
    spec.meshdir = str(assets.meshdir)
    spec.option.timestep = options.timestep
    if options.disable_warmstart:
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_WARMSTART
    for name in ROBOT_BODIES:
        spec.body(name).gravcomp = 1.0
    link7 = spec.body("panda0_link7")
    link7.add_site(
        name="ee",
        pos=[0, 0, TCP_OFFSET],
        euler=[0, 0, -0.785398],
        size=[0.005] * 3,
        rgba=[1, 0.2, 0.2, 0.6],
        group=4,
    )
    # Wrist camera looking down the fingers (camera -z = link7 +z).
    link7.add_camera(name="wrist", pos=[0.07, 0, 0.13], quat=[0, 1, 0, 0], fovy=75)
    return spec


def add_cube(
    spec: mujoco.MjSpec,
    name: str = "cube",
    pos=CUBE_POS,
    half: float = CUBE_HALF,
    rgba=(0.85, 0.15, 0.15, 1.0),
    mass: float = 0.1,
) -> mujoco.MjsBody:
    """A free cube (body `name`, free joint `{name}_joint`, geom `{name}_geom`)."""
    body = spec.worldbody.add_body(name=name, pos=list(pos))
    body.add_freejoint(name=f"{name}_joint")
    body.add_geom(
        name=f"{name}_geom",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[half] * 3,
        rgba=list(rgba),
        mass=mass,
        friction=[1.0, 0.005, 0.0001],
        condim=4,
    )
    return body


def add_home_key(spec: mujoco.MjSpec, arm_qpos=HOME_ARM_QPOS) -> None:
    """Keyframe `home`: arm in the ready pose, fingers open, objects at their default poses.

    Compiles once to read the default qpos of the free bodies, so call it after adding objects.
    """
    model = spec.compile()
    qpos = model.qpos0.copy()
    arm_adr = [model.jnt_qposadr[model.joint(j).id] for j in ARM_JOINTS]
    finger_adr = [model.jnt_qposadr[model.joint(j).id] for j in FINGER_JOINTS]
    qpos[arm_adr] = arm_qpos
    qpos[finger_adr] = FINGER_OPEN
    ctrl = np.zeros(model.nu)
    ctrl[[model.actuator(a).id for a in ARM_ACTUATORS]] = arm_qpos
    ctrl[[model.actuator(a).id for a in FINGER_ACTUATORS]] = FINGER_OPEN
    spec.add_key(name="home", qpos=qpos.tolist(), ctrl=ctrl.tolist())


# ---------------------------------------------------------------- two arms
# Two Pandas side by side behind the table, both facing +x (robot0 = right at -y, robot1 = left at
# +y: robosuite's order). Side by side rather than opposed: each arm keeps the single-arm frame (home
# pose, TCP pointing down, the same world directions), so one operator holding two phones, or two VR
# controllers, behind the robots moves both the same way, with no mirrored frame for one of them.
TWO_ARM_BASE_Y = 0.3
ARM1_PREFIX = "robot1_"


def arm_prefix(arm: int) -> str:
    """Name prefix of arm `arm`'s joints, actuators, bodies, TCP site and wrist camera.

    Arm 0 keeps the single-arm names (so every single-arm task and tool is unchanged); arm i > 0 is
    an attached copy with `robot{i}_` before every name."""
    return "" if arm == 0 else f"robot{arm}_"


@dataclass(frozen=True)
class ArmNames:
    """The MuJoCo names of one arm of a scene."""

    prefix: str

    @property
    def joints(self) -> tuple[str, ...]:
        return tuple(self.prefix + j for j in ARM_JOINTS)

    @property
    def fingers(self) -> tuple[str, ...]:
        return tuple(self.prefix + j for j in FINGER_JOINTS)

    @property
    def actuators(self) -> tuple[str, ...]:
        return tuple(self.prefix + a for a in ARM_ACTUATORS)

    @property
    def finger_actuators(self) -> tuple[str, ...]:
        return tuple(self.prefix + a for a in FINGER_ACTUATORS)

    @property
    def site(self) -> str:
        return self.prefix + "ee"


def arm_names(arm: int) -> ArmNames:
    return ArmNames(arm_prefix(arm))


def two_panda_spec(assets: PandaAssets | None = None, options: SceneOptions | None = None) -> mujoco.MjSpec:
    """Two Pandas side by side on the table (robot0 at y = -0.3, robot1 at y = +0.3), no objects."""
    spec = panda_table_spec(assets, options)
    x, _, z = ROBOT_BASE_POS
    spec.body("robot_base").pos = [x, -TWO_ARM_BASE_Y, z]
    other = panda_table_spec(assets, options)
    base = other.body("robot_base")
    base.pos = [x, TWO_ARM_BASE_Y, z]
    spec.worldbody.add_frame().attach_body(base, ARM1_PREFIX, "")
    # The front camera further back and higher, so both arms and the space between them are in view.
    spec.camera("front").pos = [1.0, 0.0, 1.45]
    return spec


def add_home_key_arms(spec: mujoco.MjSpec, n_arms: int, arm_qpos=HOME_ARM_QPOS) -> None:
    """`add_home_key` for every arm of a multi-arm scene: each arm in the ready pose, fingers open."""
    model = spec.compile()
    qpos = model.qpos0.copy()
    ctrl = np.zeros(model.nu)
    for arm in range(n_arms):
        names = arm_names(arm)
        qpos[[model.jnt_qposadr[model.joint(j).id] for j in names.joints]] = arm_qpos
        qpos[[model.jnt_qposadr[model.joint(j).id] for j in names.fingers]] = FINGER_OPEN
        ctrl[[model.actuator(a).id for a in names.actuators]] = arm_qpos
        ctrl[[model.actuator(a).id for a in names.finger_actuators]] = FINGER_OPEN
    spec.add_key(name="home", qpos=qpos.tolist(), ctrl=ctrl.tolist())


def lift_spec(assets: PandaAssets | None = None, options: SceneOptions | None = None) -> mujoco.MjSpec:
    """The Lift task: a 5 cm cube on the table 0.5 m in front of the robot base."""
    spec = panda_table_spec(assets, options)
    add_cube(spec)
    add_home_key(spec)
    return spec

"""Task registry: what a worker can simulate, by name.

A task bundles the model builder, the control rate, the operator's limits (workspace box and speed
caps the controller enforces) and the task's own reset randomisation and success check. Adding a
task is a builder in `worker.scene` plus one `register(TaskSpec(...))` call here.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from worker import scene

BuildSpec = Callable[[], mujoco.MjSpec]
SuccessFn = Callable[[mujoco.MjModel, mujoco.MjData], bool]
ResetFn = Callable[[mujoco.MjModel, mujoco.MjData, np.random.Generator], None]


def _no_reset(model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
    return None


@dataclass(frozen=True)
class RenderSpec:
    """Video quality of a task: what each active slot renders and encodes every `fps_divisor` ticks.

    On a CPU renderer (Mesa llvmpipe) the cost is set by triangles, MSAA and extra passes, not by
    resolution: measured with the decimated meshes, ~2-6 ms per 128x128 frame with everything off,
    2x that with 4x MSAA or reflections, and ~110 ms with shadows (two 4096² shadow maps). Defaults
    are the cheap look; a GPU node can afford more.
    """

    width: int = 128
    height: int = 128
    camera: str = "front"
    msaa: int = 0  # offscreen multisamples (vis.quality.offsamples)
    reflections: bool = False
    shadows: bool = False
    fps_divisor: int = 1  # render every n-th tick: 1 = the task rate (20 fps at 20 Hz)
    bitrate_kbps: int = 0  # 0: by size, ~150 kbps at 128², ~400 at 256²

    @property
    def bitrate(self) -> int:
        """Target bit/s: 150 kbps at 128², growing with pixels^0.7 (~400 kbps at 256²)."""
        if self.bitrate_kbps:
            return self.bitrate_kbps * 1000
        return max(100_000, round(150_000 * (self.width * self.height / 128**2) ** 0.7))


@dataclass(frozen=True)
class TaskSpec:
    """One task. Positions are world coordinates in metres; the workspace bounds the TCP target."""

    name: str
    description: str
    build_spec: BuildSpec
    success: SuccessFn
    reset: ResetFn = _no_reset
    substeps: int = 25  # physics steps per control tick: 25 x 2 ms = one 20 Hz tick
    hz: float = 20.0
    # z floor: the fingertips end 3.5 cm below the TCP, so 3 cm keeps them just off the table.
    workspace_min: tuple[float, float, float] = (-0.25, -0.35, scene.TABLE_TOP_Z + 0.03)
    workspace_max: tuple[float, float, float] = (0.35, 0.35, scene.TABLE_TOP_Z + 0.55)
    max_lin_speed: float = 0.5  # m/s of the TCP target
    max_ang_speed: float = 2.0  # rad/s of the TCP target
    objects: tuple[str, ...] = ()  # bodies whose pose (pos + wxyz quat) forms the `object` observation
    render: RenderSpec = RenderSpec()

    @property
    def dt(self) -> float:
        return 1.0 / self.hz

    def build_model(self) -> mujoco.MjModel:
        return self.build_spec().compile()


TASKS: dict[str, TaskSpec] = {}


def with_timestep(task: TaskSpec, timestep: float) -> TaskSpec:
    """The task with another physics timestep, substeps adjusted so a tick still spans 1/hz.

    A coarser step is cheaper (5 ms x 10 costs ~2.3x less than 2 ms x 25 here) at some contact
    fidelity; the timestep is recorded with every demo so replay uses the same physics."""
    substeps = round(1.0 / (task.hz * timestep))
    if substeps < 1 or abs(substeps * timestep * task.hz - 1.0) > 1e-6:
        raise ValueError(f"timestep {timestep} s does not divide one {1000 / task.hz:.0f} ms tick")
    base = task.build_spec

    def build() -> mujoco.MjSpec:
        spec = base()
        spec.option.timestep = timestep
        return spec

    return dataclasses.replace(task, build_spec=build, substeps=substeps)


def timestep_of(task: TaskSpec) -> float:
    return 1.0 / (task.hz * task.substeps)


def register(task: TaskSpec) -> TaskSpec:
    if task.name in TASKS:
        raise ValueError(f"task {task.name!r} is already registered")
    TASKS[task.name] = task
    return task


def get_task(name: str) -> TaskSpec:
    try:
        return TASKS[name]
    except KeyError:
        known = ", ".join(sorted(TASKS)) or "none"
        raise KeyError(f"unknown task {name!r}; known tasks: {known}") from None


# ---------------------------------------------------------------- lift

LIFT_HEIGHT = 0.04  # success: cube at least this far above its rest height
LIFT_XY_NOISE = 0.03  # reset: cube position uniform in +-3 cm (x, y), yaw uniform


def _free_qpos_adr(model: mujoco.MjModel, joint: str) -> int:
    return int(model.jnt_qposadr[model.joint(joint).id])


def lift_reset(model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
    """Shift the cube a little in x/y and turn it about z, from its keyframe pose."""
    adr = _free_qpos_adr(model, "cube_joint")
    data.qpos[adr : adr + 2] = np.asarray(scene.CUBE_POS[:2]) + rng.uniform(-LIFT_XY_NOISE, LIFT_XY_NOISE, 2)
    data.qpos[adr + 2] = scene.CUBE_POS[2]
    yaw = rng.uniform(-np.pi / 4, np.pi / 4)
    data.qpos[adr + 3 : adr + 7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))


def lift_success(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    adr = _free_qpos_adr(model, "cube_joint")
    return bool(data.qpos[adr + 2] >= model.qpos0[adr + 2] + LIFT_HEIGHT)


LIFT = register(
    TaskSpec(
        name="lift",
        description="Pick up the red cube and lift it at least 4 cm off the table.",
        build_spec=scene.lift_spec,
        success=lift_success,
        reset=lift_reset,
        objects=("cube",),
    )
)

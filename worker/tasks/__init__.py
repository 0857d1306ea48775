"""Task registry: what a worker can simulate, by name, found through the `cobalt.tasks` entry points.

A task bundles the model builder, the control rate, the operator's limits (workspace box and speed
caps the controller enforces), its reset randomisation, success check, staged sub-goals, cameras and
a scripted expert. Each built-in task is one module of this package (`worker.tasks.lift`, ...); a
lab adds its own in its own package by declaring an entry point (docs/tasks.md):

    [project.entry-points."cobalt.tasks"]
    my_task = "my_package.my_module:TASK"

The value is a `TaskSpec` (or a zero-argument callable returning one). Entry points are loaded
lazily, the first time a task is looked up, so a broken third-party task fails only when it is used
(with its name in the error), never the worker of another task.
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from worker import scene

if TYPE_CHECKING:
    from worker.experts.base import Expert

log = logging.getLogger("cobalt.worker.tasks")

ENTRY_POINT_GROUP = "cobalt.tasks"
# The built-in task modules, also declared as entry points in pyproject.toml. Listed here as well so
# a source checkout whose installed metadata predates a task (an editable install made before the
# task existed) still finds it.
BUILTIN_MODULES = (
    "worker.tasks.lift",
    "worker.tasks.stack",
    "worker.tasks.cleanup",
    "worker.tasks.mug_cleanup",
    "worker.tasks.coffee",
    "worker.tasks.pour",
    "worker.tasks.assembly",
    "worker.tasks.kitchen",
    "worker.tasks.calib_position",
    "worker.tasks.calib_rotation",
    "worker.tasks.calib_pose",
    "worker.tasks.eval_position",
    "worker.tasks.eval_rotation",
    "worker.tasks.eval_pose",
    "worker.tasks.eval_trace",
    "worker.tasks.two_arm_lift",
    "worker.tasks.two_arm_transport",
)

BuildSpec = Callable[[], mujoco.MjSpec]
SuccessFn = Callable[[mujoco.MjModel, mujoco.MjData], bool]
ResetFn = Callable[[mujoco.MjModel, mujoco.MjData, np.random.Generator], None]
ExpertFactory = Callable[..., "Expert"]
# A scored task's per-attempt metrics from its recorded observations (by key, (T, ...)) and step
# times (s): must include `score` (0..100). Stored with the demo and in the operator's profile.
ScoreFn = Callable[[Mapping[str, np.ndarray], np.ndarray], dict[str, float]]
# After each tick's latch: the task updates its own sim-only bodies from the state and the stage (e.g.
# hides a marker), returning the stage (a restored state may tell a later one than `reached`).
StageFn = Callable[[mujoco.MjModel, mujoco.MjData, int], int]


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
class SubGoal:
    """One stage of a task: a readable name and a predicate on the physics state.

    Stages are latched in order: stage k counts as reached the first tick its predicate holds after
    stages 0..k-1 were reached, so a stage that is undone later (a drawer opened, then closed again)
    stays reached. `stages_reached` computes the same from a recorded state sequence.
    """

    name: str
    check: SuccessFn


DEFAULT_TIMESTEP_REASON = (
    "2 ms x 25 substeps: robosuite's setting, which robomimic's datasets were recorded at; no "
    "coarser step has been measured for this task (benchmarks/bench_timestep.py measures one)"
)


@dataclass(frozen=True)
class TaskSpec:
    """One task. Positions are world coordinates in metres; the workspace bounds the TCP target."""

    name: str
    description: str
    build_spec: BuildSpec
    success: SuccessFn
    reset: ResetFn = _no_reset
    substeps: int = 25  # physics steps per control tick: 25 x 2 ms = one 20 Hz tick
    # Why this timestep is the task's default (`cobalt tasks`, the catalog): each task says it, and
    # a measured choice cites its table (docs/benchmarks.md, benchmarks/bench_timestep.py).
    timestep_reason: str = DEFAULT_TIMESTEP_REASON
    hz: float = 20.0
    # z floor: the fingertips end 3.5 cm below the TCP, so 3 cm keeps them just off the table.
    workspace_min: tuple[float, float, float] = (-0.25, -0.35, scene.TABLE_TOP_Z + 0.03)
    workspace_max: tuple[float, float, float] = (0.35, 0.35, scene.TABLE_TOP_Z + 0.55)
    max_lin_speed: float = 0.5  # m/s of the TCP target
    max_ang_speed: float = 2.0  # rad/s of the TCP target
    objects: tuple[str, ...] = ()  # bodies whose pose (pos + wxyz quat) forms the `object` observation
    render: RenderSpec = RenderSpec()
    cameras: tuple[str, ...] = ("front", "wrist")  # every camera a renderer may use; render.camera first
    subgoals: tuple[SubGoal, ...] = ()  # staged progress, in order (HUD, dataset)
    expert: ExpertFactory | None = None  # scripted expert: expert(seed=..., **params) -> Expert
    source: str = ""  # where the task comes from: "module:attr" of its definition
    # A sequential task (e.g. kitchen: the switch goes on, then off) whose end state alone cannot
    # tell whether the sequence happened: success also needs every sub-goal reached, in order.
    success_needs_all_subgoals: bool = False
    # Curriculum tasks (worker/tasks/curriculum.py) score each attempt instead of a binary success;
    # `curriculum` says which kind and stage (calibration / evaluation) they are, for clients.
    score: ScoreFn | None = None
    curriculum: Mapping[str, Any] | None = None
    # Arms in robot order (robot0, robot1, ...): ("main",) for a single Panda, ("right", "left") for
    # the two-arm tasks (robosuite's order). Arm i's joints, actuators and TCP site carry
    # `scene.arm_prefix(i, len(arms))`; its command key is PoolKeys.cmd(session, "" if i == 0 else arm).
    arms: tuple[str, ...] = ("main",)
    # Per-arm TCP workspace (min, max), in `arms` order; empty: every arm uses workspace_min/max.
    arm_workspaces: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = ()
    # Dwell: a sub-goal latches only once its check has held this many consecutive ticks (0 or 1: at
    # once). The calibration tasks use it so that a target is held, not brushed past.
    dwell_ticks: int = 0
    # Runs after every latch (stepping, reset, restore, replay alike), so what it writes into the
    # state is recorded and replays exactly; it may only read the state and the stage.
    on_stage: StageFn | None = None

    @property
    def dt(self) -> float:
        return 1.0 / self.hz

    def workspace_of(self, arm: int) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """The TCP workspace (min, max) of arm `arm` (its index in `arms`)."""
        if self.arm_workspaces:
            return self.arm_workspaces[arm]
        return self.workspace_min, self.workspace_max

    def build_model(self) -> mujoco.MjModel:
        return self.build_spec().compile()

    def stage(self, model: mujoco.MjModel, data: mujoco.MjData, reached: int) -> int:
        """Sub-goals reached after this state, given `reached` before it (latched, in order), for a
        state on its own (a reset, a restored state): a dwell counts from here."""
        return self.advance(model, data, reached, 0)[0]

    def advance(self, model: mujoco.MjModel, data: mujoco.MjData, reached: int, held: int) -> tuple[int, int]:
        """(sub-goals reached, ticks the next one's check has held) after this tick's state, given
        them before it. Without a dwell every satisfied sub-goal latches at once, in order; with one,
        the current sub-goal latches after `dwell_ticks` consecutive satisfied ticks, and a tick
        outside it starts the count again."""
        reached, held = self._latch(model, data, reached, held)
        if self.on_stage is not None:
            later = self.on_stage(model, data, reached)
            if later != reached:
                reached, held = later, 0
        return reached, held

    def _latch(self, model: mujoco.MjModel, data: mujoco.MjData, reached: int, held: int) -> tuple[int, int]:
        need = max(1, self.dwell_ticks)
        while reached < len(self.subgoals):
            if not self.subgoals[reached].check(model, data):
                return reached, 0
            held += 1
            if held < need:
                return reached, held
            reached, held = reached + 1, 0
        return reached, 0

    def succeeded(self, model: mujoco.MjModel, data: mujoco.MjData, stage: int) -> bool:
        """The success the worker reports and records, given the sub-goals reached so far."""
        if self.success_needs_all_subgoals and stage < len(self.subgoals):
            return False
        return bool(self.success(model, data))

    def info(self) -> dict[str, Any]:
        """What clients and tools are told about the task (the gateway's catalog entry)."""
        return {
            "name": self.name,
            "description": self.description,
            "rate_hz": self.hz,
            "workspace": {"min": list(self.workspace_min), "max": list(self.workspace_max)},
            "max_linear_speed": self.max_lin_speed,
            "max_angular_speed": self.max_ang_speed,
            "cameras": list(self.cameras),
            "objects": list(self.objects),
            "subgoals": [g.name for g in self.subgoals],
            "physics_timestep": timestep_of(self),
            "physics_timestep_reason": self.timestep_reason,
            "scored": self.score is not None,
            "curriculum": dict(self.curriculum) if self.curriculum is not None else None,
            "arms": list(self.arms),
            **(
                {
                    "arm_workspaces": {
                        arm: {"min": list(self.workspace_of(i)[0]), "max": list(self.workspace_of(i)[1])}
                        for i, arm in enumerate(self.arms)
                    }
                }
                if len(self.arms) > 1
                else {}
            ),
        }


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


def stages_reached(task: TaskSpec, model: mujoco.MjModel, datas: Iterable[mujoco.MjData]) -> list[int]:
    """The latched stage after each of a sequence of states (what the worker records per step)."""
    out, reached, held = [], 0, 0
    for d in datas:
        reached, held = task.advance(model, d, reached, held)
        out.append(reached)
    return out


# ---------------------------------------------------------------- the registry

TASKS: dict[str, TaskSpec] = {}
_discovered = False


def register(task: TaskSpec) -> TaskSpec:
    if task.name in TASKS:
        raise ValueError(f"task {task.name!r} is already registered")
    missing = [c for c in (task.render.camera,) if c not in task.cameras]
    if missing:
        raise ValueError(f"task {task.name!r}: render camera {missing[0]!r} is not in its cameras")
    TASKS[task.name] = task
    return task


def _load(value: Any, where: str) -> None:
    task = value() if callable(value) and not isinstance(value, TaskSpec) else value
    if not isinstance(task, TaskSpec):
        raise TypeError(f"entry point {where} gave {type(task).__name__}, not a TaskSpec")
    existing = TASKS.get(task.name)
    if existing is not None and existing.source == (task.source or where):
        return  # discovered again (discover(force=True))
    if existing is not None:
        raise ValueError(f"task {task.name!r} from {where} is already registered by {existing.source}")
    TASKS[task.name] = dataclasses.replace(task, source=task.source or where)


def discover(force: bool = False) -> dict[str, TaskSpec]:
    """Register the built-in tasks and every `cobalt.tasks` entry point (once); returns the registry."""
    global _discovered
    if _discovered and not force:
        return TASKS
    _discovered = True
    _load_builtins()
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.value in {f"{m}:TASK" for m in BUILTIN_MODULES}:
            continue
        try:
            _load(ep.load(), ep.value)
        except Exception as exc:  # one broken plugin must not hide the others
            log.warning("task entry point %s = %s failed to load: %s", ep.name, ep.value, exc)
            _broken[ep.name] = f"{ep.value}: {type(exc).__name__}: {exc}"
    return TASKS


_broken: dict[str, str] = {}


def _load_builtins() -> None:
    for module in BUILTIN_MODULES:
        _load(importlib.import_module(module).TASK, f"{module}:TASK")


def get_task(name: str) -> TaskSpec:
    discover()
    try:
        return TASKS[name]
    except KeyError:
        if name in _broken:
            raise KeyError(f"task {name!r} is installed but failed to load: {_broken[name]}") from None
        known = ", ".join(sorted(TASKS)) or "none"
        raise KeyError(f"unknown task {name!r}; known tasks: {known}") from None


def broken() -> dict[str, str]:
    """Entry points that failed to load: name -> why."""
    discover()
    return dict(_broken)


def all_tasks() -> list[TaskSpec]:
    """Every installed task, by name."""
    return [TASKS[n] for n in sorted(discover())]


_load_builtins()  # the built-in tasks are there from the first import; plugins on first lookup

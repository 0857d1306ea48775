"""Gymnasium environments for every task, built from the worker's own parts.

A policy must be trained and evaluated in the simulator the data came from, so nothing here is a
second implementation: the model, reset distribution and success check are the task's
(`worker.tasks`), stepping and the IK are the engine's (`worker.engine.VectorEnv`), the action is
the recorded action (`worker.actions`: a normalized delta of the TCP target, decoded from the
previous applied target exactly as the worker applies it), the observations are the recorded
observation keys (`VectorEnv.observations`), and `get_state` is the recorded `states` row. So a
recorded demo's actions, stepped from its first state, reproduce its states (tests check ≤ 1e-6).

Ids: `cobalt/<Task>-v0` (`cobalt/Lift-v0`), registered for every task when this module is imported:
`gymnasium.make("worker.gym_env:cobalt/Lift-v0")` imports it for you. `make_vector(task, n)` is the
vectorized variant on the engine's batching (one model, n MjData, one batched IK per step).
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from worker import actions as act
from worker.engine import VectorEnv, make_engine
from worker.tasks import TASKS, TaskSpec, get_task, timestep_of, with_timestep

NAMESPACE = "cobalt"
DEFAULT_HORIZON = 400  # steps: 20 s at 20 Hz, twice a scripted Lift demo


def env_id(task: str) -> str:
    """`lift` -> `cobalt/Lift-v0`, `pick_place` -> `cobalt/PickPlace-v0`."""
    return f"{NAMESPACE}/{''.join(w.capitalize() for w in task.split('_'))}-v0"


def resolve_task(
    task: str | TaskSpec, timestep: float | None = None, substeps: int | None = None
) -> TaskSpec:
    """The task as recorded: `env_kwargs` of our files carry `timestep` and `substeps`."""
    spec = get_task(task) if isinstance(task, str) else task
    if timestep and abs(timestep - timestep_of(spec)) > 1e-12:
        spec = with_timestep(spec, timestep)
    if substeps is not None and int(substeps) != spec.substeps:
        raise ValueError(
            f"task {spec.name!r}: {substeps} substeps do not fit timestep {timestep_of(spec)} s at "
            f"{spec.hz} Hz ({spec.substeps} do)"
        )
    return spec


class TaskSlots:
    """N slots of one task stepped by recorded actions: the state both env classes wrap.

    Holds the applied TCP target of each slot (the worker's `_applied_pos/_applied_quat`): an
    action is decoded from it, not from the measured pose, as the worker does. A multi-arm task
    keeps one target per arm row (slot x A + arm) and its action is the arms' actions concatenated
    in robot order (robot0's 7, then robot1's: `action_dim`).
    """

    def __init__(
        self, task: TaskSpec, n: int, threads: int = 1, model: Any = None, engine: str = "mujoco"
    ) -> None:
        """`model`: a compiled MjModel to run instead of the task's (replay from a stored model);
        `engine`: the one that recorded the demo (mujoco or warp)."""
        self.task = task
        self.engine = make_engine(engine, task, n, threads=threads, model=model)
        self.n = n
        self.arms = A = len(task.arms)
        self.action_dim = act.ACTION_DIM * A
        self.max_step = task.max_lin_speed * task.dt
        self.max_turn = task.max_ang_speed * task.dt
        if A == 1:
            self.lo = np.asarray(task.workspace_min, dtype=float)
            self.hi = np.asarray(task.workspace_max, dtype=float)
            self.target_pos, self.target_quat = self.engine.ee_poses(list(range(n)))
        else:  # one workspace box per arm row
            boxes = [task.workspace_of(a) for a in range(A)]
            self.lo = np.tile(np.array([b[0] for b in boxes], dtype=float), (n, 1))
            self.hi = np.tile(np.array([b[1] for b in boxes], dtype=float), (n, 1))
            self.target_pos, self.target_quat = self.engine.ee_poses_rows(list(range(n)))
        self.gripper = np.zeros(n * A)

    def reset(self, slot: int, rng: np.random.Generator | int | None) -> None:
        """Home keyframe, then the task's reset randomisation drawn from `rng` (the worker's reset)."""
        self.engine.reset(slot, seed=rng)  # default_rng(Generator) is that generator
        self._anchor(slot)

    def set_state(
        self, slot: int, state: np.ndarray, target: tuple[np.ndarray, np.ndarray] | None = None
    ) -> None:
        """Restore a recorded state; the target restarts at the TCP pose (as after a slot reset)."""
        state = np.asarray(state, dtype=float)
        if state.shape != (self.engine.state_size,):
            raise ValueError(
                f"state has shape {state.shape}, this task's state is ({self.engine.state_size},)"
            )
        self.engine.set_state(slot, state)
        self._anchor(slot)
        if target is not None:
            rows = self._rows([slot])
            self.target_pos[rows], self.target_quat[rows] = target

    def _rows(self, slots: list[int] | np.ndarray) -> np.ndarray:
        slots = np.asarray(slots, dtype=int)
        return slots if self.arms == 1 else self.engine.rows_of(slots)

    def _anchor(self, slot: int) -> None:
        if self.arms == 1:
            pos, quat = self.engine.ee_pose(slot)
        else:
            pos, quat = self.engine.ee_poses_rows([slot])
        rows = self._rows([slot])
        self.target_pos[rows], self.target_quat[rows] = pos, quat
        self.gripper[rows] = 0.0

    def step(self, actions: np.ndarray, active: np.ndarray) -> None:
        """Apply one action (k, action_dim) to each active slot (k = number of active slots)."""
        slots = np.flatnonzero(active)
        if slots.size == 0:
            return
        idx = self._rows(slots)
        a = np.clip(np.asarray(actions, dtype=float).reshape(idx.size, act.ACTION_DIM), -1.0, 1.0)
        p, q, g = act.decode_batch(
            self.target_pos[idx], self.target_quat[idx], a, self.max_step, self.max_turn
        )
        lo, hi = (self.lo, self.hi) if self.arms == 1 else (self.lo[idx], self.hi[idx])
        self.target_pos[idx] = np.clip(p, lo, hi)  # the controller's workspace box
        self.target_quat[idx] = q
        self.gripper[idx] = g
        self.engine.step(self.target_pos, self.target_quat, self.gripper, active)


def observation_space(engine: VectorEnv) -> spaces.Dict:
    """A Box per recorded observation key, shaped like the recorded rows (float64, unbounded)."""
    sample = engine.observation(0)
    return spaces.Dict(
        {k: spaces.Box(-np.inf, np.inf, shape=np.shape(v), dtype=np.float64) for k, v in sample.items()}
    )


ACTION_SPACE = spaces.Box(-1.0, 1.0, shape=(act.ACTION_DIM,), dtype=np.float64)


def action_space(task: TaskSpec) -> spaces.Box:
    """The recorded action's space: 7 per arm, robot0's first."""
    if len(task.arms) == 1:
        return ACTION_SPACE
    return spaces.Box(-1.0, 1.0, shape=(act.ACTION_DIM * len(task.arms),), dtype=np.float64)


class Renderers:
    """Offscreen renderers by (camera, height, width), made on first use (one GL context each)."""

    def __init__(self, task: TaskSpec, model: mujoco.MjModel) -> None:
        self.task, self.model = task, model
        self._by_key: dict[tuple[str, int, int], Any] = {}

    def render(
        self,
        data: mujoco.MjData,
        camera: str | None = None,
        height: int | None = None,
        width: int | None = None,
    ) -> np.ndarray:
        from worker.render import SlotRenderer  # imports the GL backend only when a frame is asked for

        spec = self.task.render
        key = (camera or spec.camera, int(height or spec.height), int(width or spec.width))
        renderer = self._by_key.get(key)
        if renderer is None:
            renderer = SlotRenderer(
                self.model, dataclasses.replace(spec, camera=key[0], height=key[1], width=key[2])
            )
            self._by_key[key] = renderer
        return renderer.render(data).copy()

    def close(self) -> None:
        for renderer in self._by_key.values():
            renderer.close()
        self._by_key.clear()


class CobaltEnv(gymnasium.Env):
    """One slot of a task as a gymnasium env: the dataset's actions, observations and states.

    Reward is the recorded reward (1.0 while the task succeeds, else 0.0); an episode terminates on
    success unless `terminate_on_success=False`; the time limit comes from the registration.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: str = "lift",
        render_mode: str | None = None,
        timestep: float | None = None,
        substeps: int | None = None,
        width: int | None = None,
        height: int | None = None,
        camera: str | None = None,
        terminate_on_success: bool = True,
        engine: str = "mujoco",
    ) -> None:
        """`engine`: the physics engine (`mujoco` or `warp`); a file's `env_kwargs.engine` names the
        one its demos were recorded with, and replay is exact only on that one."""
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode {render_mode!r}; supported: {self.metadata['render_modes']}")
        self.task = resolve_task(task, timestep, substeps)
        self.metadata = {**self.metadata, "render_fps": self.task.hz}
        self.render_mode = render_mode
        self.slots = TaskSlots(self.task, 1, engine=engine)
        self.engine = self.slots.engine
        self.observation_space = observation_space(self.engine)
        self.action_space = action_space(self.task)
        self.terminate_on_success = terminate_on_success
        self._view = (camera, height, width)
        self._renderers = Renderers(self.task, self.engine.model)
        self._one = np.array([True])

    @property
    def model(self) -> mujoco.MjModel:
        return self.engine.model

    @property
    def data(self) -> mujoco.MjData:
        return self.engine.data[0]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """The task's reset distribution, seeded. `options={"state": row}` starts from a recorded state."""
        super().reset(seed=seed)
        if options and options.get("state") is not None:
            self.slots.set_state(0, options["state"])
        else:
            self.slots.reset(0, self.np_random)
        return self._obs(), self._info()

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        self.slots.step(np.asarray(action)[None], self._one)
        success = self.engine.success(0)
        return (
            self._obs(),
            float(success),
            bool(success and self.terminate_on_success),
            False,
            self._info(success),
        )

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return self.render_camera(*self._view)

    def render_camera(
        self, camera: str | None = None, height: int | None = None, width: int | None = None
    ) -> np.ndarray:
        """RGB (H, W, 3) uint8 from one of the task's cameras (default: the task's video camera)."""
        return self._renderers.render(self.data, camera, height, width)

    def get_state(self) -> np.ndarray:
        """The flat physics state, as in the dataset's `states` rows (mjSTATE_FULLPHYSICS)."""
        return self.engine.get_state(0)

    def reset_to(self, state: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Restore a recorded state (playback); the action target restarts at its TCP pose."""
        self.slots.set_state(0, state)
        return self._obs(), self._info()

    def is_success(self) -> bool:
        return bool(self.engine.success(0))

    def close(self) -> None:
        self._renderers.close()
        self.engine.close()

    def _obs(self) -> dict[str, np.ndarray]:
        return self.engine.observation(0)

    def _info(self, success: bool | None = None) -> dict[str, Any]:
        return {"success": self.is_success() if success is None else success}


class CobaltVectorEnv(gymnasium.vector.VectorEnv):
    """n slots of one task stepped together by the engine (one batched IK, threads over slots).

    Autoreset is gymnasium's default next-step mode: the step after a sub-env ends resets it (its
    action is ignored), and returns its first observation with reward 0.
    """

    metadata: ClassVar[dict[str, Any]] = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        task: str = "lift",
        num_envs: int = 8,
        threads: int = 1,
        timestep: float | None = None,
        substeps: int | None = None,
        max_episode_steps: int | None = DEFAULT_HORIZON,
        terminate_on_success: bool = True,
    ) -> None:
        self.task = resolve_task(task, timestep, substeps)
        self.num_envs = num_envs
        self.slots = TaskSlots(self.task, num_envs, threads=threads)
        self.engine = self.slots.engine
        self.single_observation_space = observation_space(self.engine)
        self.single_action_space = action_space(self.task)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.max_episode_steps = max_episode_steps
        self.terminate_on_success = terminate_on_success
        self._steps = np.zeros(num_envs, dtype=int)
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._all = np.ones(num_envs, dtype=bool)
        self._rngs: list[np.random.Generator] = [np.random.default_rng() for _ in range(num_envs)]

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Reset every sub-env; an int seed s seeds sub-env i with s + i (as SyncVectorEnv does)."""
        if seed is not None:
            seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, int) else list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"{len(seeds)} seeds for {self.num_envs} envs")
            self._rngs = [np.random.default_rng(s) for s in seeds]
        for i in range(self.num_envs):
            self.slots.reset(i, self._rngs[i])
        self._steps[:] = 0
        self._autoreset[:] = False
        return self._obs(), {"success": self.engine.successes(range(self.num_envs))}

    def step(
        self, actions: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        actions = np.asarray(actions, dtype=float).reshape(self.num_envs, self.slots.action_dim)
        restart = self._autoreset.copy()
        for i in np.flatnonzero(restart):
            self.slots.reset(int(i), self._rngs[i])
            self._steps[i] = 0
        live = ~restart
        self.slots.step(actions[live], live)
        self._steps[live] += 1
        success = self.engine.successes(range(self.num_envs))
        rewards = np.where(live, success.astype(float), 0.0)
        terminated = live & success & self.terminate_on_success
        truncated = live & ~terminated
        truncated &= self._steps >= self.max_episode_steps if self.max_episode_steps else np.zeros_like(live)
        self._autoreset = terminated | truncated
        return self._obs(), rewards, terminated, truncated, {"success": success}

    def _obs(self) -> dict[str, np.ndarray]:
        rows = self.engine.observations(range(self.num_envs))
        return {k: np.stack([r[k] for r in rows]) for k in self.single_observation_space.spaces}

    def get_states(self) -> np.ndarray:
        """`get_state` of every sub-env, (num_envs, state_size)."""
        return self.engine.states(range(self.num_envs))

    def close_extras(self, **kwargs: Any) -> None:
        self.engine.close()


def make_from_env_args(env_args: dict[str, Any], **kwargs: Any) -> gymnasium.Env:
    """The env a recording was made in, from its file's `env_args` (`{env_name, env_kwargs, ...}`)."""
    return gymnasium.make(env_id(env_args["env_name"]), **{**env_args.get("env_kwargs", {}), **kwargs})


def make_vector(task: str = "lift", num_envs: int = 8, **kwargs: Any) -> CobaltVectorEnv:
    return CobaltVectorEnv(task, num_envs, **kwargs)


def register_all() -> list[str]:
    """Register `cobalt/<Task>-v0` for every task (idempotent); returns the ids."""
    ids = []
    for name in sorted(TASKS):
        gid = env_id(name)
        if gid not in gymnasium.registry:
            gymnasium.register(
                id=gid,
                entry_point="worker.gym_env:CobaltEnv",
                kwargs={"task": name},
                max_episode_steps=DEFAULT_HORIZON,
                vector_entry_point="worker.gym_env:CobaltVectorEnv",
            )
        ids.append(gid)
    return ids


register_all()

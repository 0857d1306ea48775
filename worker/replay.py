"""Re-simulate a recorded demo: restore its first state, apply its actions through the same engine.

The worker applies `actions.decode` of the recorded action from the previous applied target, and
so does this replay (through `gym_env.TaskSlots`, the same stepping the gymnasium envs use), so a
faithful recording reproduces every recorded state (divergence 0). The
model is the exact one stored in the demo file (`model=`, MJB bytes), so a replay needs neither the
recording machine's mesh paths nor today's scene code; without it the task's current code builds
the model (`cobalt data replay --model code`: did the code change the physics?). It replays with
the engine that recorded the demo (`env_args.env_kwargs.engine`, default mujoco): MuJoCo Warp
computes in float32, so one engine does not replay the other's demos exactly.
"""

from __future__ import annotations

import numpy as np

from dataset.model import StoredModel, load_model
from dataset.replay import replay_divergence
from worker.gym_env import TaskSlots
from worker.tasks import get_task, with_timestep


class Replayer:
    """One single-slot engine per task, reused across demos."""

    def __init__(
        self,
        task: str,
        timestep: float | None = None,
        model: StoredModel | None = None,
        engine: str = "mujoco",
    ) -> None:
        self.task = get_task(task) if not timestep else with_timestep(get_task(task), timestep)
        compiled = load_model(model.mjb) if model is not None else None
        self.slots = TaskSlots(self.task, 1, model=compiled, engine=engine)
        self.env = self.slots.engine
        self._one = np.array([True])

    def _set_state(self, _model: object, _data: object, state: np.ndarray) -> None:
        self.slots.set_state(0, state)

    def _step(self, _model: object, _data: object, action: np.ndarray) -> None:
        self.slots.step(np.asarray(action)[None], self._one)

    def divergence(self, states: np.ndarray, actions: np.ndarray) -> float:
        return replay_divergence(
            self.env.model,
            states,
            actions,
            self._step,
            get_state=lambda _m, _d: self.env.get_state(0),
            set_state=self._set_state,
            make_data=lambda _m: self.env.data[0],
        )

    def close(self) -> None:
        self.env.close()

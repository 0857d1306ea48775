"""Re-simulate a recorded demo: restore its first state, apply its actions through the same engine.

The worker applies `actions.decode` of the recorded action from the previous applied target, and
so does this replay, so a faithful recording reproduces every recorded state (divergence ~0).
"""

from __future__ import annotations

import numpy as np

from dataset.replay import replay_divergence
from worker import actions as act
from worker.engine import VectorEnv
from worker.tasks import get_task, with_timestep


class Replayer:
    """One single-slot engine per task, reused across demos."""

    def __init__(self, task: str, timestep: float | None = None) -> None:
        self.task = get_task(task) if not timestep else with_timestep(get_task(task), timestep)
        self.env = VectorEnv(self.task, 1, threads=1)
        self.max_step = self.task.max_lin_speed * self.task.dt
        self.max_turn = self.task.max_ang_speed * self.task.dt
        self._pos, self._quat = self.env.ee_pose(0)

    def _set_state(self, _model: object, _data: object, state: np.ndarray) -> None:
        self.env.set_state(0, state)
        self._pos, self._quat = self.env.ee_pose(0)

    def _step(self, _model: object, _data: object, action: np.ndarray) -> None:
        pos, quat, grip = act.decode(self._pos, self._quat, action, self.max_step, self.max_turn)
        self._pos, self._quat = pos, quat
        self.env.step(pos[None], quat[None], np.array([grip]), np.array([True]))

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

"""Run an expert in process: the worker's engine, controller and action encoding, no servers.

Each tick does what the worker's tick does for one slot — the expert's command becomes a
`SessionCommand`, the batch controller turns it into a TCP target, the target goes through
`actions.encode`/`decode` from the previous applied target, and the engine steps — so a rollout here
records the same kind of demo a session through the gateway records (and replays the same way).
Time is the simulation's (tick x dt), never the wall clock.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from protocol.messages import Pose, SessionCommand
from worker import actions
from worker.control import BatchController
from worker.engine import VectorEnv
from worker.experts.base import ArmObservation, Command, Expert, Observation, split_objects
from worker.tasks import TaskSpec, get_task


@dataclass
class Rollout:
    """One episode: per step the state before it, the recorded action and the stage after it."""

    seed: int
    success: bool = False
    states: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    stages: list[int] = field(default_factory=list)
    successes: list[bool] = field(default_factory=list)

    @property
    def steps(self) -> int:
        return len(self.actions)

    def first_step_of_stage(self) -> list[int]:
        """The step at which each stage was first reached (-1: never)."""
        out = []
        for k in range(1, max(self.stages, default=0) + 1):
            out.append(next(i for i, s in enumerate(self.stages) if s >= k))
        return out


def observe(env: VectorEnv, slot: int = 0, step: int = 0) -> Observation:
    pos, quat = env.ee_pose(slot)
    arms: tuple[ArmObservation, ...] = ()
    if env.n_arms > 1:
        rows_p, rows_q = env.ee_poses_rows([slot])
        grips = env.gripper_openings_rows([slot])
        arms = tuple(ArmObservation(rows_p[a], rows_q[a], float(grips[a])) for a in range(env.n_arms))
    return Observation(
        arms=arms,
        ee_pos=pos,
        ee_quat=quat,
        gripper=env.gripper_opening(slot),
        objects=split_objects(env.object_poses([slot])[0], env.task.objects),
        stage=env.stage(slot),
        success=env.success(slot),
        step=step,
    )


def to_session_command(cmd: Command, seq: int, now_ms: float) -> SessionCommand:
    """The command as the gateway would hand it to the worker (pose mode, clutch engaged)."""
    return SessionCommand(
        seq=seq,
        t_sent=now_ms,
        t_recv=now_ms,
        mode="pose",
        pose=Pose(p=[float(x) for x in cmd.pos], q=[float(x) for x in cmd.quat]),
        engaged=True,
        gripper_closed=cmd.gripper_closed,
    )


class InProcessDriver:
    """One slot of a task's engine driven by experts, episode after episode (reusable).

    A multi-arm task's expert commands every arm (`Command.arms`); each arm goes through its own
    controller row, and the recorded action is the arms' actions concatenated in robot order."""

    def __init__(self, task: TaskSpec) -> None:
        self.task = task
        self.arms = len(task.arms)
        self.env = VectorEnv(task, 1, threads=1)
        self.control = BatchController(task, 1, task.dt, arms=self.arms)
        self.max_step = task.max_lin_speed * task.dt
        self.max_turn = task.max_ang_speed * task.dt

    def close(self) -> None:
        self.env.close()

    def __enter__(self) -> InProcessDriver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def reset(self, seed: int) -> None:
        self.env.reset(0, seed=seed)
        pos, quat = self.env.ee_poses_rows([0])
        for row in range(self.arms):
            self.control.reset(row, pos[row], quat[row])
        self._applied = (pos.copy(), quat.copy())

    def step(self, cmd: Command | None, tick: int) -> np.ndarray:
        """Apply one command (None: none received this tick) like the worker; returns the action."""
        now_ms = tick * self.task.dt * 1000.0
        per_arm = [None] * self.arms if cmd is None else list(cmd.arms or (cmd,))
        if len(per_arm) != self.arms:
            raise ValueError(
                f"task {self.task.name!r} has {self.arms} arms; the command drives {len(per_arm)}"
            )
        session_cmds = [None if c is None else to_session_command(c, tick + 1, now_ms) for c in per_arm]
        tpos, tquat, tgrip = self.control.update(session_cmds, np.ones(self.arms, dtype=bool), now_ms)
        prev_p, prev_q = self._applied
        act = actions.encode_batch(prev_p, prev_q, tpos, tquat, tgrip, self.max_step, self.max_turn)
        p, q, g = actions.decode_batch(prev_p, prev_q, act, self.max_step, self.max_turn)
        self._applied = (p, q)
        self.env.step(p, q, g, np.array([True]))
        return act.reshape(-1)  # (7,), or (7 x A,): robot0's action, then robot1's

    def run(
        self,
        expert: Expert,
        seed: int,
        max_steps: int = 600,
        hold: int = 5,
        on_step: Callable[[int, Observation], None] | None = None,
        delay: int = 0,
    ) -> Rollout:
        """Reset with `seed`, run the expert until it is done (or `max_steps`); success = at the end.

        The episode ends `hold` ticks after the expert says done, so the success is one that lasts.
        `delay`: ticks between the state the expert reacts to and the tick its command is applied —
        what the wire adds (the state goes out after a tick, the command makes the next tick or the
        one after); until a command arrives the worker holds the slot's last target.
        """
        self.reset(seed)
        out = Rollout(seed)
        left = None
        wire: deque[Command] = deque()
        for tick in range(max_steps):
            obs = observe(self.env, 0, tick)
            if on_step is not None:
                on_step(tick, obs)
            cmd = expert.act(obs)
            wire.append(cmd)
            applied = wire.popleft() if len(wire) > delay else None
            out.states.append(self.env.get_state(0))
            out.actions.append(self.step(applied, tick))
            out.stages.append(self.env.stage(0))
            out.successes.append(self.env.success(0))
            if cmd.done and left is None:
                left = hold
            if left is not None:
                left -= 1
                if left <= 0:
                    break
        out.success = bool(out.successes and out.successes[-1])
        return out


def run_in_process(task: TaskSpec, expert: Expert, seed: int, max_steps: int = 600) -> Rollout:
    with InProcessDriver(task) as driver:
        return driver.run(expert, seed, max_steps)


def expert_rollouts(task: str, seeds: list[int], max_steps: int = 600) -> list[Rollout]:
    """The named task's own expert on each seed, one driver for all (its arguments are names and
    numbers, so a process pool can run a share of the seeds: tests, benchmarks)."""
    spec = get_task(task)
    assert spec.expert is not None, f"task {task!r} has no expert"
    with InProcessDriver(spec) as driver:
        return [driver.run(spec.expert(seed=s), seed=s, max_steps=max_steps) for s in seeds]

"""The expert interface and a phase-machine base that the task experts are written in.

A `ScriptedExpert` is a list of phases; each phase names a TCP goal (from the current observation),
the gripper state, and when it is over (the TCP is within `tol` of the goal, or the gripper has
settled, or a tick budget ran out). Between goals the commanded pose moves at `speed` m/s and
`turn_speed` rad/s, below the platform's speed limit and far below its safety cut-off, the way a
careful operator moves. Noise: each goal is offset once by N(0, `noise`) in x/y and each command
jitters by N(0, `jitter`). The arm settles ~1 cm off a commanded pose (one damped IK step per
tick with a pull towards home), so once the command is at a goal the expert shifts it by a fraction
of the remaining error each tick, the way an operator nudges the device. Hesitation: with
probability `hesitation` per tick the expert holds still for 2-10 ticks. All randomness comes from
the seeded generator.

Closed loop, not a schedule: a phase ends on what the expert observes, never on elapsed ticks alone
(`max_ticks` is a safety net). A phase that changes the gripper waits until the observed opening has
moved and come to rest (the fingers closed on the part, or opened) before its `settle` ticks count,
so a command that reaches the worker a tick or two late (over the wire) grasps as firmly as in
process instead of lifting before the fingers have closed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from protocol import quat as quatlib

MAX_BIAS = 0.03  # m
EE_STILL = 0.002  # m per tick: the arm has come to rest
GRIP_MOVED = 0.02  # opening change that shows a gripper command has arrived
GRIP_STILL = 0.005  # opening change per tick below which the fingers have come to rest
DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # TCP pointing down, fingers sliding along world y (home)


@dataclass(frozen=True)
class ArmObservation:
    """One arm of a multi-arm task as a client sees it (a `state`'s `arms` entry)."""

    ee_pos: np.ndarray
    ee_quat: np.ndarray
    gripper: float


@dataclass(frozen=True)
class Observation:
    """What a client knows after one tick (built from a `state` message or from the engine).

    Multi-arm tasks fill `arms` (robot order); the top-level ee and gripper are the first arm's."""

    ee_pos: np.ndarray  # (3,) world m
    ee_quat: np.ndarray  # (4,) wxyz
    gripper: float  # opening 0 closed .. 1 open
    objects: Mapping[str, tuple[np.ndarray, np.ndarray]]  # body -> (pos (3,), quat wxyz (4,))
    stage: int = 0  # sub-goals reached
    success: bool = False
    step: int = 0
    arms: tuple[ArmObservation, ...] = ()

    def for_arm(self, arm: int) -> Observation:
        """This observation as arm `arm` sees it: its own TCP and gripper at the top level."""
        if not self.arms:
            return self
        a = self.arms[arm]
        return dataclasses.replace(self, ee_pos=a.ee_pos, ee_quat=a.ee_quat, gripper=a.gripper, arms=())

    @classmethod
    def from_state(cls, msg: Mapping[str, Any], objects: Sequence[str]) -> Observation:
        """From a `state` message; `objects` are the task's object names (`task_info.objects`)."""
        flat = np.asarray((msg.get("obs") or {}).get("object", []), dtype=float)
        if flat.size != 7 * len(objects):
            raise ValueError(f"state obs.object has {flat.size} values, expected 7 x {len(objects)}")
        return cls(
            ee_pos=np.asarray(msg["ee"]["p"], dtype=float),
            ee_quat=np.asarray(msg["ee"]["q"], dtype=float),
            gripper=float(msg["gripper"]),
            objects=split_objects(flat, objects),
            stage=int(msg.get("stage", 0)),
            success=bool(msg.get("success", False)),
            step=int(msg.get("step", 0)),
            arms=tuple(
                ArmObservation(
                    np.asarray(a["ee"]["p"], dtype=float),
                    np.asarray(a["ee"]["q"], dtype=float),
                    float(a["gripper"]),
                )
                for a in (msg.get("arms") or {}).values()
            ),
        )

    def pos(self, name: str) -> np.ndarray:
        return self.objects[name][0]

    def yaw(self, name: str) -> float:
        """Rotation of an object about world z (from its quaternion)."""
        return quatlib.yaw(self.objects[name][1])


def split_objects(flat: np.ndarray, names: Sequence[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The engine's `object` observation (pos 3 + quat 4 per body, in order) by body name."""
    return {
        n: (flat[7 * i : 7 * i + 3].copy(), flat[7 * i + 3 : 7 * i + 7].copy()) for i, n in enumerate(names)
    }


@dataclass(frozen=True)
class Command:
    """The expert's next command: a TCP pose target in world coordinates and the gripper."""

    pos: np.ndarray
    quat: np.ndarray
    gripper_closed: bool
    done: bool = False
    arms: tuple[Command, ...] = ()  # multi-arm: every arm's command in robot order (pos.. = arms[0])


class Expert(Protocol):
    def act(self, obs: Observation) -> Command: ...


@dataclass(frozen=True)
class ExpertParams:
    seed: int = 0
    speed: float = 0.25  # m/s of the commanded pose (the platform caps 0.5)
    turn_speed: float = 1.0  # rad/s
    noise: float = 0.002  # m, std of each goal's x/y offset
    jitter: float = 0.0005  # m, std of each command's position jitter
    hesitation: float = 0.01  # chance per tick to pause
    dt: float = 0.05
    correction: float = 0.15  # per tick, of the remaining error once the command is at its goal


Goal = Callable[[Observation], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class Phase:
    """Move to `goal` with the gripper `closed`; over when reached (and `until`), or after max_ticks."""

    name: str
    goal: Goal
    closed: bool
    tol: float = 0.01  # m between the TCP and the goal
    settle: int = 0  # ticks to hold once reached (e.g. the gripper closing)
    max_ticks: int = 200
    until: Callable[[Observation], bool] | None = None
    track: bool = False  # re-read the goal every tick (else it is fixed when the phase starts)


def yaw_quat(yaw: float, base: np.ndarray = DOWN) -> np.ndarray:
    """`base` turned by `yaw` about world z."""
    return quatlib.turn_z(yaw, base)


@dataclass
class ScriptedExpert:
    """Runs `phases()` in order; subclasses define the phases of their task."""

    params: ExpertParams = field(default_factory=ExpertParams)

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.params.seed)
        self._phases = list(self.phases())
        self._i = 0
        self._ticks = 0
        self._held = 0
        self._pause = 0
        self._goal: tuple[np.ndarray, np.ndarray] | None = None
        self._offset = np.zeros(3)
        self._cmd: tuple[np.ndarray, np.ndarray] | None = None
        self._bias = np.zeros(3)  # learned offset between commanded and reached TCP (the IK's sag)
        self._ee_last: np.ndarray | None = None
        self._grip_start = self._grip_last = 1.0  # observed opening at the phase's start, last tick

    def phases(self) -> Sequence[Phase]:
        raise NotImplementedError

    @property
    def phase(self) -> str:
        return self._phases[self._i].name if self._i < len(self._phases) else "done"

    def act(self, obs: Observation) -> Command:
        if self._cmd is None:  # the first command anchors at the robot's own pose
            self._cmd = (obs.ee_pos.copy(), quatlib.normalize(obs.ee_quat))
        pos, q = self._cmd
        if self._i >= len(self._phases):
            return Command(pos + self._bias, q.copy(), self._phases[-1].closed, done=True)  # hold still
        phase = self._phases[self._i]
        if self._goal is None or phase.track:
            if self._goal is None:
                self._offset = np.append(self.rng.normal(0.0, self.params.noise, 2), 0.0)
            gp, gq = phase.goal(obs)
            self._goal = (
                np.asarray(gp, dtype=float) + self._offset,
                quatlib.normalize(np.asarray(gq, float)),
            )
        goal_p, goal_q = self._goal
        if self._ticks == 0:
            self._grip_start = obs.gripper
        gripped = self._gripper_arrived(obs.gripper)
        self._grip_last = obs.gripper
        self._ticks += 1
        if self._pause > 0:
            self._pause -= 1
        elif self.rng.random() < self.params.hesitation:
            self._pause = int(self.rng.integers(2, 11))
        else:
            pos, q = self._toward(pos, q, goal_p, goal_q)
        self._cmd = (pos, q)
        still = self._ee_last is not None and float(np.linalg.norm(obs.ee_pos - self._ee_last)) < EE_STILL
        self._ee_last = obs.ee_pos.copy()
        # at the goal and the arm at rest: correct the residual, like an operator (correcting while the
        # arm still travels — a late observation — would wind the offset up and overshoot)
        if float(np.linalg.norm(pos - goal_p)) < 1e-6 and still:
            self._bias = self._bias + self.params.correction * (goal_p - obs.ee_pos)
            norm = float(np.linalg.norm(self._bias))
            if norm > MAX_BIAS:
                self._bias *= MAX_BIAS / norm
        reached = float(np.linalg.norm(obs.ee_pos - goal_p)) < phase.tol and _angle(obs.ee_quat, goal_q) < 0.1
        if reached and gripped and (phase.until is None or phase.until(obs)):
            self._held += 1
        if self._held > phase.settle or self._ticks >= phase.max_ticks:
            self._i, self._ticks, self._held, self._goal = self._i + 1, 0, 0, None
        out = pos + self._bias
        if self.params.jitter:
            out = out + self.rng.normal(0.0, self.params.jitter, 3)
        return Command(out, q.copy(), phase.closed, done=self._i >= len(self._phases))

    def _gripper_arrived(self, opening: float) -> bool:
        """True unless this phase changes the gripper and the fingers have not yet moved and stopped."""
        if self._i == 0 or self._phases[self._i - 1].closed == self._phases[self._i].closed:
            return True
        moved = abs(opening - self._grip_start) > GRIP_MOVED
        return moved and abs(opening - self._grip_last) < GRIP_STILL

    def _toward(
        self, pos: np.ndarray, q: np.ndarray, goal_p: np.ndarray, goal_q: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        step = goal_p - pos
        dist = float(np.linalg.norm(step))
        max_step = self.params.speed * self.params.dt
        pos = goal_p.copy() if dist <= max_step else pos + step * (max_step / dist)
        turn = quatlib.to_rotvec(quatlib.mul(goal_q, quatlib.conj(q)))
        angle = float(np.linalg.norm(turn))
        max_turn = self.params.turn_speed * self.params.dt
        if angle > max_turn:
            turn *= max_turn / angle
        q = quatlib.normalize(quatlib.mul(quatlib.from_rotvec(turn), q))
        return pos, (-q if q[0] < 0 else q)


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(quatlib.to_rotvec(quatlib.mul(quatlib.normalize(a), quatlib.conj(b)))))

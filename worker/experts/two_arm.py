"""Scripted experts of the two-arm tasks: one phase machine per arm, stepped in lockstep.

`PairedExpert` runs one `ScriptedExpert` per arm (robot order), each seeing its own arm's TCP and
gripper (`Observation.for_arm`). Phase k of every arm starts only once every arm has finished
phase k-1 (an arm that is ahead holds its last command), so "both grasp, then both lift" happens
together; an arm that has nothing to do in a phase waits (`wait`). Hesitation is the pair's, not the
arms': both pause together, as one operator with two devices does, so a lift stays level.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np

from protocol import quat as quatlib
from worker import scene
from worker.experts.base import (
    Command,
    ExpertParams,
    Observation,
    Phase,
    ScriptedExpert,
    yaw_quat,
)
from worker.tasks import two_arm_lift as lift_task
from worker.tasks import two_arm_transport as transport_task

Goal = Callable[[Observation], tuple[np.ndarray, np.ndarray]]


def stay(o: Observation) -> tuple[np.ndarray, np.ndarray]:
    return o.ee_pos, o.ee_quat


def wait(name: str, closed: bool) -> Phase:
    """A phase in which the arm holds where it is (another arm works)."""
    return Phase(name, stay, closed=closed, tol=1.0, settle=0)


class _ArmScript(ScriptedExpert):
    """A ScriptedExpert with its phases given, not defined by a subclass."""

    def __init__(self, phases: Sequence[Phase], params: ExpertParams) -> None:
        self._given = list(phases)
        super().__init__(params)

    def phases(self) -> Sequence[Phase]:
        return self._given


class PairedExpert:
    """Every arm's phases in lockstep; `act` returns one `Command` with `arms` filled."""

    def __init__(self, scripts: Sequence[Sequence[Phase]], params: ExpertParams) -> None:
        if len({len(s) for s in scripts}) != 1:
            raise ValueError("every arm needs the same number of phases (use `wait`)")
        self.params = params
        self.rng = np.random.default_rng(params.seed)
        quiet = dataclasses.replace(params, hesitation=0.0)
        self.arms = [
            _ArmScript(s, dataclasses.replace(quiet, seed=params.seed * 7919 + 1 + a))
            for a, s in enumerate(scripts)
        ]
        self._last: list[Command | None] = [None] * len(self.arms)
        self._pause = 0

    @property
    def phase(self) -> str:
        return " | ".join(a.phase for a in self.arms)

    def act(self, obs: Observation) -> Command:
        low = min(a._i for a in self.arms)
        pausing = False
        if self._pause > 0:
            self._pause -= 1
            pausing = True
        elif self.rng.random() < self.params.hesitation:
            self._pause = int(self.rng.integers(2, 11))
        cmds = []
        for i, arm in enumerate(self.arms):
            last = self._last[i]
            if last is None or not (pausing or arm._i > low):
                last = arm.act(obs.for_arm(i))
                self._last[i] = last
            cmds.append(last)
        done = all(c.done for c in cmds)
        first = cmds[0]
        return Command(first.pos, first.quat, first.gripper_closed, done=done, arms=tuple(cmds))


# ---------------------------------------------------------------- Two Arm Lift


def _handle_pose(o: Observation, side: int, dz: float) -> tuple[np.ndarray, np.ndarray]:
    """TCP on the middle of a handle (side -1: right, +1: left), raised by dz, fingers across the bar."""
    yaw = o.yaw("pot")
    c, s = np.cos(yaw), np.sin(yaw)
    off = np.array([0.0, side * lift_task.HANDLE_Y, lift_task.HANDLE_Z])
    p = o.pos("pot") + np.array([c * off[0] - s * off[1], s * off[0] + c * off[1], off[2] + dz])
    return p, yaw_quat(yaw)


class TwoArmLiftExpert(PairedExpert):
    """Both arms above their handles, down, close, then lift together until the pot is up and level."""

    def __init__(self, params: ExpertParams | None = None, **kw: float) -> None:
        super().__init__([self._script(-1), self._script(1)], params or ExpertParams(**kw))  # type: ignore[arg-type]

    @staticmethod
    def _script(side: int) -> list[Phase]:
        return [
            Phase("above handle", lambda o: _handle_pose(o, side, 0.10), closed=False, tol=0.015),
            Phase("descend", lambda o: _handle_pose(o, side, 0.0), closed=False, tol=0.008),
            Phase("grasp", stay, closed=True, tol=1.0, settle=8),
            Phase("lift", _up(0.16), closed=True, tol=0.02, until=lambda o: o.success, settle=4),
        ]


# ---------------------------------------------------------------- Two Arm Transport

GRASP_DZ = 0.022  # TCP above the bar's centre: fingertips clear the bin's floor, pads on 2 cm of bar
END = 0.055  # grasp this far from the bar's centre along it, one end per arm
HANDOVER = np.array([transport_task.BIN_X, 0.0, scene.TABLE_TOP_Z + 0.22])  # the bar's centre there


def _bar_end(o: Observation, side: int, dz: float) -> tuple[np.ndarray, np.ndarray]:
    """TCP on one end of the bar (side -1: its -y end), raised by dz, fingers closing across it.

    The end point follows the bar's full orientation (held by one end, it may droop)."""
    yaw = o.yaw("bar")
    end = quatlib.to_matrix(o.objects["bar"][1]) @ np.array([0.0, side * END, 0.0])
    p = o.pos("bar") + end + np.array([0.0, 0.0, dz])
    p[2] = max(p[2], scene.TABLE_TOP_Z + 0.03)
    return p, yaw_quat(yaw + np.pi / 2)


def _shift_bar_to(target: np.ndarray) -> Goal:
    """Move the TCP so the held bar's centre goes to `target` (orientation kept)."""
    return lambda o: (o.ee_pos + (target - o.pos("bar")), o.ee_quat)


def _up(dz: float, dy: float = 0.0) -> Goal:
    return lambda o: (o.ee_pos + np.array([0.0, dy, dz]), o.ee_quat)


class TwoArmTransportExpert(PairedExpert):
    """Right: pick the bar by its -y end, bring it over the middle; left: take the +y end; right lets
    go and backs off; left carries it over its bin and lets it down."""

    def __init__(self, params: ExpertParams | None = None, **kw: float) -> None:
        bin_above = np.array([transport_task.BIN_X, transport_task.BIN_Y, scene.TABLE_TOP_Z + 0.16])
        bin_in = np.array([transport_task.BIN_X, transport_task.BIN_Y, scene.TABLE_TOP_Z + 0.06])
        right = [
            Phase("above bar", lambda o: _bar_end(o, -1, 0.10), closed=False, tol=0.015),
            Phase("descend", lambda o: _bar_end(o, -1, GRASP_DZ), closed=False, tol=0.008),
            Phase("grasp", stay, closed=True, tol=1.0, settle=8),
            Phase("lift", _up(0.12), closed=True, tol=0.02),
            Phase("to handover", _shift_bar_to(HANDOVER), closed=True, tol=0.012, settle=4),
            wait("hold", closed=True),
            wait("hold", closed=True),
            wait("hold", closed=True),
            Phase("release", stay, closed=False, tol=1.0, settle=8),
            Phase("back off", _up(0.08, -0.08), closed=False, tol=0.02),
            wait("done", closed=False),
            wait("done", closed=False),
            wait("done", closed=False),
            wait("done", closed=False),
        ]
        left = [
            wait("wait", closed=False),
            wait("wait", closed=False),
            wait("wait", closed=False),
            wait("wait", closed=False),
            wait("wait", closed=False),
            Phase("above bar end", lambda o: _bar_end(o, 1, 0.10), closed=False, tol=0.015),
            Phase("descend", lambda o: _bar_end(o, 1, GRASP_DZ), closed=False, tol=0.008),
            Phase("grasp", stay, closed=True, tol=1.0, settle=8),
            wait("hold", closed=True),
            wait("hold", closed=True),
            Phase("over the bin", _shift_bar_to(bin_above), closed=True, tol=0.02),
            Phase("lower", _shift_bar_to(bin_in), closed=True, tol=0.015),
            Phase("release", stay, closed=False, tol=1.0, settle=8),
            Phase("up", _up(0.10), closed=False, tol=0.02),
        ]
        super().__init__([right, left], params or ExpertParams(**kw))  # type: ignore[arg-type]


# ---------------------------------------------------------------- wrong sequences (for the tests)


class RightOnlyLiftExpert(PairedExpert):
    """Only the right arm grasps and lifts (the left one stays home): the pot tilts, no success."""

    def __init__(self, params: ExpertParams | None = None, **kw: float) -> None:
        right = TwoArmLiftExpert._script(-1)
        right[-1] = dataclasses.replace(right[-1], until=None, max_ticks=60)
        left = [wait("home", closed=False) for _ in right]
        super().__init__([right, left], params or ExpertParams(**kw))  # type: ignore[arg-type]


class DropInTheMiddleTransportExpert(TwoArmTransportExpert):
    """The right arm lets go over the middle and the left one never takes the bar: no handover."""

    def __init__(self, params: ExpertParams | None = None, **kw: float) -> None:
        super().__init__(params, **kw)
        right, left = (a._phases for a in self.arms)
        right[5] = Phase("release early", stay, closed=False, tol=1.0, settle=8)
        for i in range(5, len(right)):
            right[i] = dataclasses.replace(right[i], closed=False)
        left[:] = [wait("home", closed=False) for _ in left]

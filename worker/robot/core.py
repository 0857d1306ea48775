"""The robot worker's pure core: one slot bound to one arm, one control cycle per `step`.

`RobotCore.step` takes everything the cycle depends on as values (the control-stream entries, the
session's latest command, the driver's reading, the camera's last frame time, whether Redis answered,
the time) and returns effects for the shell to carry out in order: stop, recover, move, gripper,
episode start/finish, record, publish. No driver, Redis or clock is touched here.

Safety, stricter than in simulation, in this order of precedence each cycle:

1. `estop` (a control op) is applied before anything else in the cycle, whatever else arrived with
   it: the arm is stopped in this very cycle and stays stopped until the operator sends `reset`.
2. A driver fault (a reflex, a user stop, a lost connection: the reading's mode or errors; or a
   frozen state: the arm's own clock, `robot_time_s`, has not moved for `STALE_STATE_MS` of worker
   time, so the readings no longer describe the arm and it ignores its targets) is shown to the
   operator with the recovery action, and a frozen state is also sent a stop; `reset` runs the arm's
   error recovery (a new connection first for a frozen state or a lost connection:
   `Recover(reconnect=True)`), and control resumes only once a reading is clean again, which for a
   frozen state means that the clock has moved again.
3. Redis lost (`link_ok` false): hold.
4. Stale video: no camera frame within `stale_video_ms`, or, when the client reports the newest
   frame it displayed (the command's `frame`, a worker tick), that frame was published more than
   `stale_video_ms` ago on the worker's clock (the operator's video froze, or never started).
   Control is locked out until frames resume.
5. Stale command (no new command within `stale_command_ms`, measured on the worker's own clock,
   so clock skew between gateway and worker does not matter): hold. A gateway that dies therefore
   holds the arm within ~100 ms.
6. The simulation's controller (`worker.control.BatchController`, one slot: clutch, workspace box,
   speed per cycle, the 3× velocity cut-off), then `Tracker`: bounded speed and acceleration in the
   robot frame.

Holding stops the arm where it is: the cycle that enters a hold (stale command or video, Redis lost,
the cut-off, no command yet) emits `Stop`, the driver brakes within the arm's limits, and the target
follows the measured pose until control resumes from there. Every cycle while a session is attached
is recorded, holds included.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from math import nan
from typing import Any

import numpy as np

from protocol.messages import EePose, RobotFault, RobotReport, RobotState, SessionCommand
from worker.actions import raw_command
from worker.control import BatchController
from worker.robot.driver import RobotReading
from worker.robot.limits import RobotLimits, Tracker
from worker.slots import SlotTable
from worker.tick import SWEEP_TICKS  # the simulation workers' sweep period: the same retries

RECOVER_ACTION = "send reset"
_ONE = np.ones(1, dtype=bool)  # the controller's one slot is always active
RECOVER_GRACE_MS = 1000.0  # after a recovery, how long the arm's state may still show the fault
# How long (worker clock, ms) the arm's clock (`RobotReading.robot_time_s`) may stand still before the
# state counts as frozen, a fault. libfranka streams the arm's state at 1 kHz, so a live clock moves
# between any two control cycles (50 ms), even franky-sim's at 10-25 % of real time on a loaded
# machine; franky's connection has been seen to stop taking motions while its `state` kept the clock
# of that moment (mode idle, no errors): a frozen arm that ignores every command, with no hold shown.
# Ten cycles: long enough that a slow but live clock, or one late reading, never trips it; short
# enough that the operator is told well before they would give up on the arm.
STALE_STATE_MS = 500.0
STALE_STATE = "stale_state"  # the frozen state's fault: its mode and its one error
RECONNECT_MODES = frozenset({STALE_STATE, "disconnected"})  # faults that `reset` recovers on a new connection


class Hold(StrEnum):
    ESTOP = "estop"
    FAULT = "fault"
    LINK = "link_lost"
    VIDEO = "stale_video"
    COMMAND = "stale_command"
    NO_COMMAND = "no_command"
    CUTOFF = "cutoff"


HOLD_CODES = {None: 0, **{h: i + 1 for i, h in enumerate(Hold)}}  # recorded per step (obs "hold")


@dataclass(frozen=True)
class TickInput:
    now_ms: float  # worker clock, ms since the Unix epoch
    reading: RobotReading
    control: Sequence[Mapping[str, str]] = ()
    command: SessionCommand | None = None
    link_ok: bool = True
    video_ms: float | None = None  # capture time of the camera's newest frame; None: no camera


# ---------------------------------------------------------------- effects
@dataclass(frozen=True)
class Stop:
    reason: str


@dataclass(frozen=True)
class Recover:
    """Run the arm's error recovery; with `reconnect`, on a new connection to the arm first (its state
    froze, or the connection was lost: the old connection cannot be recovered in place)."""

    reconnect: bool = False


@dataclass(frozen=True)
class MoveTo:
    pos: np.ndarray
    quat: np.ndarray  # w, x, y, z


@dataclass(frozen=True)
class SetGripper:
    closed: bool


@dataclass(frozen=True)
class StartEpisode:
    session: str
    user: str
    device: str
    episode: int


@dataclass(frozen=True)
class FinishEpisode:
    reason: str
    operator_success: str = ""


@dataclass(frozen=True)
class RecordStep:
    action: np.ndarray
    raw: np.ndarray
    state: np.ndarray
    obs: dict[str, np.ndarray]
    times: tuple[float, float, float]  # client sent, gateway received, worker applied (s)
    moved: bool = False  # the operator has moved the target or the gripper this episode (dataset.keep)


MOTION_EPS_M = 1e-4  # a target this close to the episode's first one (m, or quaternion units) is no motion


def _target_moved(start: tuple[np.ndarray, np.ndarray], now: tuple[np.ndarray, np.ndarray]) -> bool:
    """Whether the target pose left the episode's first one (q and -q are the same rotation)."""
    dq = min(float(np.max(np.abs(now[1] - start[1]))), float(np.max(np.abs(now[1] + start[1]))))
    return float(np.max(np.abs(now[0] - start[0]))) > MOTION_EPS_M or dq > MOTION_EPS_M


@dataclass(frozen=True)
class Publish:
    session: str
    message: RobotState


@dataclass(frozen=True)
class Keyframe:
    pass


@dataclass(frozen=True)
class SweepJournals:
    """Leftover journals are due for a sweep (an episode whose upload failed, or one a crashed worker
    left): the recorder stores them again, as a simulation worker's does every SWEEP_TICKS."""


@dataclass(frozen=True)
class Faulted:
    """A new driver fault was latched (for the metrics and the log)."""

    description: str


Effect = (
    Stop
    | Recover
    | MoveTo
    | SetGripper
    | StartEpisode
    | FinishEpisode
    | RecordStep
    | Publish
    | Keyframe
    | Faulted
    | SweepJournals
)


def _fault_of(reading: RobotReading) -> dict[str, Any]:
    return {
        "mode": reading.mode,
        "errors": list(reading.errors),
        "message": reading.message[:300],
        "recover": RECOVER_ACTION,
    }


def _stale_fault(reading: RobotReading, still_ms: float) -> dict[str, Any]:
    return {
        "mode": STALE_STATE,
        "errors": [STALE_STATE],
        "message": (
            f"the arm's state stopped updating: its clock has stood at {reading.robot_time_s:.3f} s"
            f" for {still_ms / 1000.0:.1f} s (robot mode {reading.mode}); it ignores commands"
        ),
        "recover": RECOVER_ACTION,
    }


class RobotCore:
    """One arm's control cycle: control ops, safety gates, controller, tracker, record, publish."""

    def __init__(self, limits: RobotLimits, worker_id: str = "") -> None:
        self.limits = limits
        self.worker_id = worker_id
        # The twist dead-man of the simulation (250 ms) is kept; the stale gate above it is stricter.
        self.controller = BatchController(limits, 1, limits.dt, cutoff_factor=limits.cutoff_factor)
        self.tracker = Tracker(limits)
        self.table = SlotTable(1)
        self.tick = 0
        self.estop = False
        self.fault: dict[str, Any] | None = None
        self.recovering = False
        self._recover_by_ms = 0.0
        # The arm's clock in the last reading, and the worker time it first showed that value.
        self._clock, self._clock_since_ms = nan, nan
        self.hold: Hold | None = None
        self._seen: tuple[int, float, bool] | None = None  # (seq, t_recv, gripper) of the last new command
        self._seen_ms = nan  # worker time it was first seen
        self._gripper_sent: bool | None = None
        self._moving = False  # a motion was commanded since the last stop
        # tick -> when its video frame was published (worker clock), for the operator's frame reports
        self._frame_ms: dict[int, float] = {}
        self._frames_kept = 4 * math.ceil(limits.stale_video_ms / 1000.0 * limits.hz) + 64
        self._seq = -1
        self._times = (nan, nan)
        self._target = (self.tracker.pos.copy(), self.tracker.quat.copy())
        # The episode's first target and whether the operator has moved it (or the gripper) since: the
        # recorded actions are absolute targets, so dataset.keep's delta test cannot tell this itself.
        self._start_target, self._start_closed = self._target, False
        self._moved = False

    # ------------------------------------------------------------ the cycle
    def step(self, inp: TickInput) -> list[Effect]:
        effects = self._cycle(inp)  # advances the tick by one
        if self.tick % SWEEP_TICKS == 0:
            effects.append(SweepJournals())
        return effects

    def _cycle(self, inp: TickInput) -> list[Effect]:
        effects: list[Effect] = []
        reading = inp.reading
        # 1. estop first, whatever else came with it in this cycle's control entries.
        stops = [i for i, f in enumerate(inp.control) if f.get("op") == "estop"]
        if stops and not self.estop:
            self.tracker.halt()
            effects.append(Stop("estop"))
            self._moving = False
        self.estop = self.estop or bool(stops)
        last_stop = stops[-1] if stops else -1
        for i, fields in enumerate(inp.control):
            # A reset clears the estop only if the operator sent it after the estop.
            effects += self._on_control(fields, reading, inp.now_ms, clears_estop=i > last_stop)
        # 2. driver faults, a frozen state among them: latched until the operator's reset recovers the arm.
        fault = self._fault_now(reading, inp.now_ms)
        if fault is not None:
            if self.fault is None:
                self.fault = fault
                what = ", ".join(fault["errors"]) or fault["message"]
                if fault["mode"] == STALE_STATE:
                    # No reflex stopped this arm: stop it (if the connection still takes a stop).
                    self.tracker.halt()
                    effects.append(Stop(STALE_STATE))
                    self._moving = False
                    what = fault["message"]
                effects.append(Faulted(f"{fault['mode']}: {what}"))
            elif self.recovering and inp.now_ms > self._recover_by_ms:
                # The recovery did not take (the arm's state lags it by a few cycles at most): say
                # so, and wait for another reset.
                self.fault = {**fault, "recovery_failed": True}
                self.recovering = False
        elif self.fault is not None and self.recovering:
            self.fault, self.recovering = None, False
            self._rebase(reading)
        slot = self.table.slots[0]
        if not slot.active:
            if self._moving:  # the operator left while the arm moved: it stops where it is
                effects.append(Stop("no_session"))
                self._moving = False
            self._rebase(reading)  # the next operator starts from where the arm really is
            self.tick += 1
            return effects
        cmd = inp.command
        if cmd is not None:
            key = (cmd.seq, cmd.t_recv, cmd.gripper_closed)
            if key != self._seen:
                self._seen, self._seen_ms = key, inp.now_ms
                self._seq, self._times = cmd.seq, (cmd.t_sent, cmd.t_recv)
        self.hold = self._gate(inp)
        if self.hold is None:
            # The controller's clock is the gateway's receive time plus the age we measured ourselves.
            ctl_now = (cmd.t_recv + (inp.now_ms - self._seen_ms)) if cmd is not None else inp.now_ms
            tpos, tquat, tgrip = self.controller.update([cmd], _ONE, ctl_now)
            if self.controller.cutoff[0]:
                self.hold = Hold.CUTOFF
            else:
                pos, q = self.tracker.step(tpos[0], tquat[0])
                self._target = (pos, q)
                self._moved = self._moved or _target_moved(self._start_target, self._target)
                effects.append(MoveTo(pos, q))
                self._moving = True
            closed = bool(tgrip[0] >= 0.5)
            self._moved = self._moved or closed != self._start_closed
            if closed != self._gripper_sent:
                self._gripper_sent = closed
                effects.append(SetGripper(closed))
        if self.hold in (Hold.ESTOP, Hold.FAULT):
            self._moving = False  # stopped above, or by the arm's own reflex
        elif self.hold is not None:
            effects += self._stop_in_place(reading)
        effects.append(self._record(inp, cmd))
        slot.step += 1
        if inp.link_ok:
            effects.append(Publish(slot.session, self._state(inp, slot.episode, slot.step)))
        self.tick += 1
        self._frame_ms[self.tick] = inp.now_ms  # the shell stamps this cycle's frame with the new tick
        self._frame_ms.pop(self.tick - self._frames_kept, None)
        return effects

    def _fault_now(self, reading: RobotReading, now_ms: float) -> dict[str, Any] | None:
        """The fault this reading shows: the driver's own, else a frozen state (the arm's clock has
        stood still for STALE_STATE_MS); None when it is clean. A clock that moves at all, however
        slowly, or jumps back (a new connection, a restarted arm), is live; the first reading starts
        the count."""
        if reading.robot_time_s != self._clock:
            self._clock, self._clock_since_ms = reading.robot_time_s, now_ms
        if reading.faulted:
            return _fault_of(reading)
        still_ms = now_ms - self._clock_since_ms
        return _stale_fault(reading, still_ms) if still_ms >= STALE_STATE_MS else None

    def _stop_in_place(self, reading: RobotReading) -> list[Effect]:
        """A hold stops the arm where it is: the arm lags its target (by ~2 cm at speed on franky-sim),
        so merely sending no new target would let it run on to the last one."""
        effects: list[Effect] = [Stop(str(self.hold))] if self._moving else []
        self._moving = False
        # Follow the arm while it brakes, so control resumes from where it came to rest.
        self.tracker.reset(reading.ee_pos, reading.ee_quat)
        self._target = (self.tracker.pos.copy(), self.tracker.quat.copy())
        return effects

    def _gate(self, inp: TickInput) -> Hold | None:
        lim = self.limits
        if self.estop:
            return Hold.ESTOP
        if self.fault is not None:
            return Hold.FAULT
        if not inp.link_ok:
            return Hold.LINK
        if inp.video_ms is not None:
            if not inp.now_ms - inp.video_ms <= lim.stale_video_ms:
                return Hold.VIDEO  # the camera froze
            frame = inp.command.frame if inp.command is not None else None
            if frame is not None:  # the client reports what it shows: that picture must be fresh too
                shown_ms = self._frame_ms.get(frame)
                if shown_ms is None or not inp.now_ms - shown_ms <= lim.stale_video_ms:
                    return Hold.VIDEO  # the operator's video froze (or never started)
        if self._seen is None:
            return Hold.NO_COMMAND
        if not inp.now_ms - self._seen_ms <= lim.stale_command_ms:
            return Hold.COMMAND
        return None

    # ------------------------------------------------------------ control ops
    def _on_control(
        self, fields: Mapping[str, str], reading: RobotReading, now_ms: float, clears_estop: bool
    ) -> list[Effect]:
        op = fields.get("op", "")
        if op == "estop":
            return []  # applied above
        if op == "keyframe":
            held = self.table.slots[0].active and self.table.slots[0].session == fields.get("session")
            return [Keyframe()] if held else []
        try:
            slot = int(fields.get("slot", -1))
        except ValueError:
            return []
        was_active = self.table.slots[0].active
        why = self.table.apply(op, slot, fields.get("session", ""), dict(fields))
        if why is None:
            return []
        effects: list[Effect] = []
        if was_active:
            reason = {"attach": "preempted", "detach": "leave"}.get(why, why)
            effects.append(FinishEpisode(reason, fields.get("operator_success", "")))
        if why == "reset":  # the operator's recovery action: clear the estop, recover a fault
            self.estop = self.estop and not clears_estop
            if self.fault is not None:
                self.recovering = True
                self._recover_by_ms = now_ms + RECOVER_GRACE_MS
                effects.append(Recover(reconnect=self.fault["mode"] in RECONNECT_MODES))
        self._rebase(reading)
        self._seen, self._seen_ms, self._seq, self._times = None, nan, -1, (nan, nan)
        state = self.table.slots[0]
        self._start_target, self._start_closed = self._target, bool(self._gripper_sent)
        self._moved = False
        if state.active:
            effects.append(StartEpisode(state.session, state.user, state.device, state.episode))
            effects.append(Keyframe())
        return effects

    def detach_all(self, reading: RobotReading) -> list[Effect]:
        """Our registration lapsed (Redis was cut off) and the registry gave the slot away."""
        effects: list[Effect] = [FinishEpisode("worker_reaped")] if self.table.detach_all() else []
        self._rebase(reading)
        self._seen, self._seen_ms, self._seq, self._times = None, nan, -1, (nan, nan)
        return effects

    @property
    def session(self) -> str:
        return self.table.slots[0].session

    @property
    def seq(self) -> int:
        """The last command seq seen (-1: none since the episode began)."""
        return self._seq

    @property
    def t_recv(self) -> float:
        """Gateway receive time (ms) of that command; NaN if none."""
        return self._times[1]

    def _rebase(self, reading: RobotReading) -> None:
        """Controller and tracker start again from the arm's measured pose, at rest."""
        gripper = float(self.controller.gripper[0])
        self.controller.reset(0, reading.ee_pos, reading.ee_quat)
        self.controller.gripper[0] = gripper  # never open the gripper on its own: it may hold something
        self.tracker.reset(reading.ee_pos, reading.ee_quat)
        self._target = (self.tracker.pos.copy(), self.tracker.quat.copy())

    # ------------------------------------------------------------ outputs
    def _record(self, inp: TickInput, cmd: SessionCommand | None) -> RecordStep:
        r = inp.reading
        pos, q = self._target
        grip = float(bool(self._gripper_sent))
        state = np.concatenate([r.q, r.dq, r.ee_pos, r.ee_quat, [r.gripper_width]]).astype(float)
        obs = {
            "robot0_eef_pos": np.asarray(r.ee_pos, dtype=float),
            "robot0_eef_quat": np.asarray(r.ee_quat, dtype=float),
            "robot0_joint_pos": np.asarray(r.q, dtype=float),
            "robot0_joint_vel": np.asarray(r.dq, dtype=float),
            "robot0_gripper_width": np.array([r.gripper_width]),
            "robot_time": np.array([r.robot_time_s]),  # the arm's own clock, s
            "hold": np.array([HOLD_CODES[self.hold]], dtype=np.int8),
        }
        t_sent, t_recv = self._times
        return RecordStep(
            action=np.concatenate([pos, q, [grip]]),
            raw=raw_command(cmd),
            state=state,
            obs=obs,
            times=(t_sent / 1000.0, t_recv / 1000.0, inp.now_ms / 1000.0),
            moved=self._moved,
        )

    def _state(self, inp: TickInput, episode: int, step: int) -> RobotState:
        r = inp.reading
        t_sent, t_recv = self._times
        opening = min(1.0, max(0.0, float(r.gripper_width) / self.limits.gripper_max_width))
        return RobotState(
            session=self.table.slots[0].session,
            worker=self.worker_id,
            tick=self.tick,
            seq=self._seq,
            t_sent=0.0 if t_sent != t_sent else t_sent,  # NaN (no command yet) is not JSON
            t_recv=0.0 if t_recv != t_recv else t_recv,
            t_applied=inp.now_ms,
            ee=EePose(np.round(r.ee_pos, 5).tolist(), np.round(r.ee_quat, 5).tolist()),
            gripper=round(opening, 4),
            success=False,
            cutoff=bool(self.controller.cutoff[0]),
            clamped=bool(self.controller.clamped[0]),
            episode=episode,
            step=step,
            hold=None if self.hold is None else str(self.hold),
            estop=self.estop,
            fault=None if self.fault is None else RobotFault(**self.fault),
            recover=RECOVER_ACTION if (self.estop or self.fault is not None) else None,
            robot=RobotReport(
                mode=r.mode,
                time=float(r.robot_time_s),
                q=np.round(np.asarray(r.q, dtype=float), 5).tolist(),
                target=EePose(np.round(self._target[0], 5).tolist(), np.round(self._target[1], 5).tolist()),
            ),
        )

"""The worker's pure tick core: commands and control ops in, effects out (no Redis, MuJoCo or clock).

One tick, as the shell (worker/service.py) drives it:

1. `control(msg)` for each control-stream message (`protocol.streams.ControlMessage`): returns what
   the shell must do to slots
   (end the recorded episode, reset the slot, ask for a keyframe, start the next episode). After a
   reset the shell reads the robot's new pose and hands it back through `reseeded()`.
2. `reads()` says which session's latest command to read for which slot; `plan(read, now_ms)` takes
   what was read and returns the targets to step every slot towards (the recorded action decoded,
   so live control and replay share the arithmetic). A command older than the one already applied
   (a lower seq) is ignored; a command read for a session that no longer holds the slot is dropped.
3. `after_step(plan, t_applied_ms, ...)` takes what the engine reports after stepping and returns
   the journal rows and the state messages to publish (rows first: a state a client saw is on disk).
4. `end_tick()` closes the tick and says whether leftover journals are due for a sweep.

Per-slot bookkeeping (who holds a slot, its episode and step, the last applied seq and command
times, the last applied target) lives here, so every rule is unit-tested without servers. `Drain`
decides when a draining worker may exit.

Multi-arm tasks (`arms`, A names in robot order): the seq, command times, controller and applied
target are kept per arm row (row = slot x A + arm; with one arm a row is a slot). The shell reads
one command key per arm (`command_keys`) and hands each back as (slot, session, cmd, arm); the
recorded action is every arm's 7 concatenated, robot0 first, and the state message carries `arms`.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import nan

import numpy as np

from protocol.messages import ArmState, EePose, SessionCommand, State, StateObs, state_encoder
from protocol.streams import ControlMessage
from worker import actions
from worker.control import BatchController, Limits
from worker.slots import SlotTable

SWEEP_TICKS = 100  # every ~5 s at 20 Hz, finalize journals that a crashed worker left behind
_XYZW = np.array([1, 2, 3, 0])  # wxyz -> xyzw: recorded targets follow robosuite's order

# Why a slot's episode ends, as the recording stores it, per control op.
END_REASONS = {"attach": "preempted", "detach": "leave"}


# ---------------------------------------------------------------- effects of control ops
@dataclass(frozen=True)
class EndEpisode:
    """Close the slot's recorded episode (if one is open) for this reason."""

    slot: int
    reason: str
    operator_success: str = ""  # "1", "0" or "" (no verdict)


@dataclass(frozen=True)
class ResetSlot:
    """Reset the slot's simulation; the shell then reports the new pose through `reseeded()`."""

    slot: int


@dataclass(frozen=True)
class Keyframe:
    """The slot's picture jumps or a viewer needs a reference: start a new group of pictures."""

    slot: int


@dataclass(frozen=True)
class SetView:
    """Show these cameras in the session's video (one, or several side by side), from the next frame."""

    slot: int
    session: str
    cameras: tuple[str, ...]


@dataclass(frozen=True)
class StartEpisode:
    """Open a recorded episode for the session that now holds the slot."""

    slot: int
    session: str
    user: str
    device: str
    episode: int


@dataclass(frozen=True)
class EpisodeEvent:
    """Record an event in the slot's open episode (pair/unpair: a device started or stopped driving
    `arm`), so the demo says who drove which arm when."""

    slot: int
    op: str
    arm: str
    user: str
    device: str


SlotEffect = EndEpisode | ResetSlot | Keyframe | StartEpisode | SetView | EpisodeEvent
# One command read by the shell: (slot, session, cmd) for the first arm, or with the arm's index.
Read = tuple[int, str, SessionCommand | None] | tuple[int, str, SessionCommand | None, int]


# ---------------------------------------------------------------- one tick's plan and outcome
@dataclass(frozen=True)
class Plan:
    """What to step: targets for all n slots (only `active` ones are stepped) and what was applied."""

    slots: list[int]  # the attached slots, ascending
    idx: np.ndarray  # the same as an index array
    active: np.ndarray  # (n,) bool
    actions: np.ndarray  # (k, 7 x A): the recorded action of each attached slot (robot0's 7 first)
    commands: list[SessionCommand | None]  # (k,): the command each one applied (None: none yet)
    pos: np.ndarray  # (n x A, 3) applied TCP targets, one row per arm (row = slot x A + arm)
    quat: np.ndarray  # (n x A, 4) wxyz
    gripper: np.ndarray  # (n x A,) 0 open .. 1 closed
    # multi-arm: every arm's applied command per attached slot, robot order (commands[j] = [0])
    arm_commands: list[list[SessionCommand | None]] | None = None


@dataclass(frozen=True)
class Recorded:
    """The journal rows' controller side of one tick's stepped slots, as (k, ...) columns, row j for
    slots[j] (the shell adds the physics states and observations, and hands them to the recorder at
    once)."""

    slots: list[int]
    actions: np.ndarray  # (k, 7 x A): the recorded actions
    raw: np.ndarray  # (k, RAW_ACTION_DIM x A): every arm's applied command as received (actions.raw_row)
    commands: list[SessionCommand | None]  # the first arm's applied command per slot
    success: np.ndarray  # (k,) bool
    times: np.ndarray  # (k, 3): client sent, gateway received, worker applied (s)
    # the commanded target `action` set: pos (k, 3 x A), quat (k, 4 x A) xyzw (robosuite order),
    # gripper (k, A), every arm's concatenated in robot order
    target: dict[str, np.ndarray]
    arm_commands: list[list[SessionCommand | None]] | None = None  # multi-arm: every arm's, per slot


@dataclass(frozen=True)
class Outcome:
    records: Recorded | None  # None when not recording
    states: list[tuple[str, int, bytes]]  # (session, slot, encoded `State`) for the fenced publish


class TickCore:
    """All N slots of one worker: slot table, controllers, applied targets, per-slot seq and times."""

    def __init__(
        self,
        limits: Limits,
        n: int,
        worker_id: str,
        recording: bool = False,
        arms: tuple[str, ...] = ("main",),
    ) -> None:
        self.n, self.worker_id, self.recording = n, worker_id, recording
        self.arms = tuple(arms)
        self.n_arms = A = len(self.arms)
        rows = n * A
        self.dt = float(limits.dt)
        self.table = SlotTable(n)
        self.controller = BatchController(limits, n, self.dt, arms=A)
        self.tick = 0
        self.seqs = [-1] * rows  # per arm row
        self.cmd_times: list[tuple[float, float]] = [(0.0, 0.0)] * rows
        self._last: list[SessionCommand | None] = [None] * rows
        self.applied_pos = np.zeros((rows, 3))
        self.applied_quat = np.tile([1.0, 0.0, 0.0, 0.0], (rows, 1))
        self.max_step = float(limits.max_lin_speed) * self.dt
        self.max_turn = float(limits.max_ang_speed) * self.dt

    # ------------------------------------------------------------ control ops
    def control(self, msg: ControlMessage) -> list[SlotEffect]:
        """One control-stream message (attach, detach, reset, discard, end, keyframe) -> slot effects."""
        slot = msg.slot
        if msg.op == "keyframe":  # media service: a viewer attached or lost its reference
            held = 0 <= slot < self.n and self.table.slots[slot].session == msg.session
            return [Keyframe(slot)] if held else []
        if msg.op == "view":  # the gateway checked the names against the task's cameras
            held = 0 <= slot < self.n and self.table.slots[slot].session == msg.session
            cameras = tuple(c for c in msg.cameras.split(",") if c)
            return [SetView(slot, msg.session, cameras)] if held and cameras else []
        if msg.op in ("pair", "unpair"):  # a device of the session starts/stops driving an arm
            held = 0 <= slot < self.n and self.table.slots[slot].session == msg.session
            if not held:
                return []
            if msg.arm in self.arms:  # another device's seqs start over: none of its commands is stale
                self.seqs[slot * self.n_arms + self.arms.index(msg.arm)] = -1
            return [EpisodeEvent(slot, msg.op, msg.arm, msg.user, msg.device)]
        why = self.table.apply(msg.op, slot, msg.session, {"user": msg.user, "device": msg.device})
        if why is None:
            return []
        effects: list[SlotEffect] = [
            EndEpisode(slot, END_REASONS.get(why, why), msg.operator_success),
            ResetSlot(slot),
            Keyframe(slot),  # attach, reset, discard, end: the picture jumps
        ]
        state = self.table.slots[slot]
        if state.active:
            effects.append(StartEpisode(slot, state.session, state.user, state.device, state.episode))
        return effects

    def detach_all(self, reason: str = "worker_reaped") -> list[SlotEffect]:
        """(Re-)registration: every held slot's session lives elsewhere now."""
        effects: list[SlotEffect] = []
        for slot in self.table.detach_all():
            effects += [EndEpisode(slot, reason), ResetSlot(slot)]
        return effects

    def reseeded(self, slot: int, ee_pos: np.ndarray, ee_quat: np.ndarray) -> None:
        """The slot was reset and its robot now stands at this TCP pose: control starts from there.

        Multi-arm: ee_pos (A, 3), ee_quat (A, 4), every arm's TCP in robot order."""
        A = self.n_arms
        pos = np.asarray(ee_pos, dtype=float).reshape(A, 3)
        quat = np.asarray(ee_quat, dtype=float).reshape(A, 4)
        for a in range(A):
            row = slot * A + a
            self.controller.reset(row, pos[a], quat[a])
            self.applied_pos[row], self.applied_quat[row] = pos[a], quat[a]
            self.seqs[row] = -1
            self.cmd_times[row] = (0.0, 0.0)
            self._last[row] = None

    # ------------------------------------------------------------ the tick
    def reads(self) -> list[tuple[int, str]]:
        """(slot, session) of every attached slot: whose latest command to read this tick."""
        return [(i, s.session) for i, s in enumerate(self.table.slots) if s.active]

    def command_keys(self, session: str) -> list[tuple[int, str]]:
        """(arm index, arm key name) of the command keys to read for a session: `PoolKeys.cmd(session,
        name)`, "" for the first arm (today's key, every single-arm task)."""
        return [(a, "" if a == 0 else arm) for a, arm in enumerate(self.arms)]

    @property
    def used(self) -> int:
        return self.table.used

    def plan(self, read: list[Read], now_ms: float) -> Plan | None:
        """Targets of every attached slot from the commands read; None when no slot is attached.

        `read` items are (slot, session, cmd) for the first arm, or (slot, session, cmd, arm index)."""
        slots = self.table.active
        if not slots:
            return None
        A = self.n_arms
        got = {
            slot * A + (rest[0] if rest else 0): cmd
            for slot, session, cmd, *rest in read
            if self.table.slots[slot].session == session
        }
        n = self.n
        idx = np.array(slots, dtype=int)
        rows = idx if A == 1 else (idx[:, None] * A + np.arange(A)[None]).reshape(-1)
        active = np.zeros(n, dtype=bool)
        active[idx] = True
        row_active = active if A == 1 else np.repeat(active, A)
        cmds: list[SessionCommand | None] = [None] * (n * A)
        for row in rows.tolist():
            cmd = got.get(row)
            if cmd is not None and cmd.seq < self.seqs[row]:
                cmd = self._last[row]  # stale: keep applying the newest command seen
            elif cmd is not None:
                self.seqs[row] = cmd.seq
                self.cmd_times[row] = (cmd.t_sent, cmd.t_recv)
                self._last[row] = cmd
            cmds[row] = cmd
        tpos, tquat, tgrip = self.controller.update(cmds, row_active, now_ms)
        # Apply exactly what is recorded: decode(encode(target)) from the last applied target.
        prev_p, prev_q = self.applied_pos[rows], self.applied_quat[rows]
        acts = actions.encode_batch(
            prev_p, prev_q, tpos[rows], tquat[rows], tgrip[rows], self.max_step, self.max_turn
        )
        p, q, g = actions.decode_batch(prev_p, prev_q, acts, self.max_step, self.max_turn)
        self.applied_pos[rows], self.applied_quat[rows] = p, q
        grip = np.zeros(n * A)
        grip[rows] = g
        applied = [cmds[s * A] for s in slots]
        per_arm = None if A == 1 else [[cmds[s * A + a] for a in range(A)] for s in slots]
        if A > 1:
            acts = acts.reshape(len(slots), A * actions.ACTION_DIM)
        return Plan(slots, idx, active, acts, applied, self.applied_pos, self.applied_quat, grip, per_arm)

    def after_step(
        self,
        plan: Plan,
        t_applied_ms: float,
        success: np.ndarray,
        ee_pos: np.ndarray,
        ee_quat: np.ndarray,
        gripper_opening: np.ndarray,
        stages: np.ndarray | None = None,
        objects: np.ndarray | None = None,
    ) -> Outcome:
        """Journal rows and state messages of the stepped slots (engine readings are (k, ·) rows).

        `stages` (k,): sub-goals reached; `objects` (k, 7 x objects): the task's object observation,
        sent as the state's `obs` so a scripted client or a policy sees the objects. Multi-arm:
        ee_pos (k x A, 3), ee_quat (k x A, 4), gripper_opening (k x A,) are arm rows (robot order)."""
        A = self.n_arms
        records: Recorded | None = None
        if self.recording:
            # Every recorded slot's rows at once (fancy indexing copies: the plan's rows move on)
            k = len(plan.slots)
            rows = (plan.idx[:, None] * A + np.arange(A)[None]).reshape(-1)
            first = (plan.idx * A).tolist()  # the first arm's command times (the state's seq is its seq too)
            times = np.empty((k, 3))
            times[:, :2] = [self.cmd_times[r] if self.seqs[r] >= 0 else (nan, nan) for r in first]
            times[:, :2] /= 1000.0
            times[:, 2] = t_applied_ms / 1000.0
            per_arm = plan.arm_commands or [[c] for c in plan.commands]
            records = Recorded(
                list(plan.slots),
                plan.actions,
                np.array(
                    [[v for c in cmds for v in actions.raw_row(c)] for cmds in per_arm], dtype=np.float64
                ).reshape(k, actions.RAW_ACTION_DIM * A),
                list(plan.commands),
                np.array(success, dtype=bool),
                times,
                {
                    "pos": plan.pos[rows].reshape(k, 3 * A),
                    "quat": plan.quat[rows][:, _XYZW].reshape(k, 4 * A),
                    "gripper": plan.gripper[rows].reshape(k, A),
                },
                plan.arm_commands,
            )
        if A > 1:
            return Outcome(
                records,
                self._arm_states(
                    plan, t_applied_ms, success, ee_pos, ee_quat, gripper_opening, stages, objects
                ),
            )
        ps, qs = np.round(ee_pos, 5).tolist(), np.round(ee_quat, 5).tolist()
        grips = np.round(gripper_opening, 4).tolist()
        idx = plan.idx
        cutoff, clamped = self.controller.cutoff[idx].tolist(), self.controller.clamped[idx].tolist()
        stage = [0] * len(plan.slots) if stages is None else np.asarray(stages).tolist()
        obj = None if objects is None else np.round(objects, 5).tolist()
        states = []
        for j, slot in enumerate(plan.slots):
            held = self.table.slots[slot]
            held.step += 1
            t_sent, t_recv = self.cmd_times[slot]
            message = State(
                session=held.session,
                worker=self.worker_id,
                tick=self.tick,
                seq=self.seqs[slot],
                t_sent=t_sent,
                t_recv=t_recv,
                t_applied=t_applied_ms,
                ee=EePose(ps[j], qs[j]),
                gripper=grips[j],
                success=bool(success[j]),
                stage=int(stage[j]),
                obs=None if obj is None else StateObs(obj[j]),
                cutoff=cutoff[j],
                clamped=clamped[j],
                episode=held.episode,
                step=held.step,
            )
            states.append((held.session, slot, state_encoder.encode(message)))
        return Outcome(records, states)

    def _arm_states(
        self,
        plan: Plan,
        t_applied_ms: float,
        success: np.ndarray,
        ee_pos: np.ndarray,
        ee_quat: np.ndarray,
        gripper_opening: np.ndarray,
        stages: np.ndarray | None,
        objects: np.ndarray | None,
    ) -> list[tuple[str, int, bytes]]:
        """State messages of a multi-arm task: `arms` carries every arm; the top level is arm 0's."""
        A = self.n_arms
        ps, qs = np.round(ee_pos, 5).tolist(), np.round(ee_quat, 5).tolist()
        grips = np.round(gripper_opening, 4).tolist()
        rows = (plan.idx[:, None] * A + np.arange(A)[None]).reshape(-1)
        cutoff, clamped = self.controller.cutoff[rows].tolist(), self.controller.clamped[rows].tolist()
        stage = [0] * len(plan.slots) if stages is None else np.asarray(stages).tolist()
        obj = None if objects is None else np.round(objects, 5).tolist()
        states = []
        for j, slot in enumerate(plan.slots):
            held = self.table.slots[slot]
            held.step += 1
            t_sent, t_recv = self.cmd_times[slot * A]
            arms = {
                arm: ArmState(
                    EePose(ps[j * A + a], qs[j * A + a]),
                    grips[j * A + a],
                    cutoff[j * A + a],
                    clamped[j * A + a],
                )
                for a, arm in enumerate(self.arms)
            }
            first = arms[self.arms[0]]
            message = State(
                session=held.session,
                worker=self.worker_id,
                tick=self.tick,
                seq=self.seqs[slot * A],
                t_sent=t_sent,
                t_recv=t_recv,
                t_applied=t_applied_ms,
                ee=first.ee,
                gripper=first.gripper,
                success=bool(success[j]),
                stage=int(stage[j]),
                obs=None if obj is None else StateObs(obj[j]),
                cutoff=first.cutoff,
                clamped=first.clamped,
                episode=held.episode,
                step=held.step,
                arms=arms,
            )
            states.append((held.session, slot, state_encoder.encode(message)))
        return states

    def video_slots(self, plan: Plan | None, fenced: set[str]) -> list[tuple[int, str, int]]:
        """(slot, session, seq) whose frame to publish: attached and not given away by the registry."""
        if plan is None:
            return []
        return [
            (s, self.table.slots[s].session, self.seqs[s * self.n_arms])
            for s in plan.slots
            if self.table.slots[s].session not in fenced
        ]

    def end_tick(self) -> bool:
        """Close the tick; True when leftover journals are due for a sweep."""
        self.tick += 1
        return self.tick % SWEEP_TICKS == 0


class Drain:
    """When a draining worker may exit: its last session left, or its grace period ran out.

    A worker drains on SIGTERM or when the registry marks it draining; it stays registered (the
    registry gives a draining worker no new session) and keeps serving the sessions it has.
    Times are seconds on any monotonic clock, passed in.
    """

    def __init__(self, grace_s: float) -> None:
        self.grace_s = grace_s
        self.since: float | None = None

    @property
    def draining(self) -> bool:
        return self.since is not None

    def start(self, now: float) -> bool:
        """Begin draining (idempotent); True the first time, when the registry must be told."""
        if self.since is not None:
            return False
        self.since = now
        return True

    def done(self, now: float, used: int) -> bool:
        return self.since is not None and (used == 0 or now - self.since >= self.grace_s)

"""The worker's tick core without Redis or MuJoCo: control ops, commands and time in, effects out.

The "robot" here is perfect: after each step its TCP stands exactly at the applied target, which
is what the shell would read back from the engine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgspec
import numpy as np
import pytest

from protocol.messages import Pose, SessionCommand, Twist
from protocol.streams import ControlMessage
from worker.actions import RAW_ACTION_DIM
from worker.control import DEADMAN_MS
from worker.tick import (
    SWEEP_TICKS,
    Drain,
    EndEpisode,
    EpisodeEvent,
    Keyframe,
    Outcome,
    ResetSlot,
    StartEpisode,
    TickCore,
)


@dataclass(frozen=True)
class Limits:
    workspace_min: tuple[float, float, float] = (-1.0, -1.0, 0.0)
    workspace_max: tuple[float, float, float] = (1.0, 1.0, 2.0)
    max_lin_speed: float = 1.0  # 5 cm per 50 ms tick
    max_ang_speed: float = 2.0
    dt: float = 0.05


E0 = np.array([0.1, 0.2, 0.9])
QE0 = np.array([1.0, 0.0, 0.0, 0.0])


def op(name: str, slot: int | str, session: str, **extra: str) -> ControlMessage:
    """A control-stream entry as XREAD returns it (bytes), parsed as the worker shell does."""
    fields = {b"op": name.encode(), b"slot": str(slot).encode(), b"session": session.encode()}
    fields.update({k.encode(): v.encode() for k, v in extra.items()})
    msg = ControlMessage.from_fields(fields)
    assert msg is not None
    return msg


def attach(core: TickCore, slot: int, session: str, **extra: str) -> list:
    effects = core.control(op("attach", slot, session, **extra))
    carry_out(core, effects)
    return effects


def carry_out(core: TickCore, effects: list) -> None:
    """The shell's part: a reset slot's robot goes home (E0) and the core is told so."""
    for e in effects:
        if isinstance(e, ResetSlot):
            core.reseeded(e.slot, E0, QE0)


def pose(p, seq: int, engaged: bool = True, t: float = 0.0) -> SessionCommand:
    return SessionCommand(
        seq=seq,
        t_sent=t,
        t_recv=t,
        mode="pose",
        pose=Pose(p=list(p), q=[1.0, 0.0, 0.0, 0.0]),
        engaged=engaged,
    )


def twist(v, seq: int, t_recv: float) -> SessionCommand:
    return SessionCommand(
        seq=seq, t_sent=t_recv, t_recv=t_recv, mode="twist", twist=Twist(v=list(v), w=[0.0, 0.0, 0.0])
    )


def tick(core: TickCore, cmds: dict[int, SessionCommand | None], now_ms: float = 0.0) -> tuple[Outcome, list]:
    """One tick: read what the sessions holding the slots wrote, step a perfect robot, publish."""
    read = [(slot, session, cmds.get(slot)) for slot, session in core.reads()]
    plan = core.plan(read, now_ms)
    assert plan is not None
    idx = plan.idx
    out = core.after_step(
        plan, now_ms + 1.0, np.zeros(len(idx), bool), plan.pos[idx], plan.quat[idx], np.ones(len(idx))
    )
    core.end_tick()
    return out, [msgspec.json.decode(m) for _, _, m in out.states]


def ee(state: dict) -> np.ndarray:
    return np.array(state["ee"]["p"])


@pytest.fixture
def core() -> TickCore:
    c = TickCore(Limits(), 4, "w1", recording=True)
    attach(c, 1, "s1", user="ada", device="phone")
    return c


# ---------------------------------------------------------------- slot attach / detach
def test_attach_starts_a_fresh_episode_for_the_new_session() -> None:
    c = TickCore(Limits(), 4, "w1")
    effects = attach(c, 2, "s9", user="ada", device="phone")
    assert effects == [
        EndEpisode(2, "preempted"),
        ResetSlot(2),
        Keyframe(2),
        StartEpisode(2, "s9", "ada", "phone", 0),
    ]
    assert c.reads() == [(2, "s9")] and c.used == 1
    _, [state] = tick(c, {})
    assert state["type"] == "state" and state["session"] == "s9" and state["worker"] == "w1"
    assert state["seq"] == -1 and state["step"] == 1 and state["episode"] == 0
    assert ee(state) == pytest.approx(E0)


def test_detach_ends_the_episode_and_frees_the_slot(core: TickCore) -> None:
    assert core.control(op("detach", 1, "someone-else")) == []  # not theirs
    effects = core.control(op("detach", 1, "s1"))
    assert effects == [EndEpisode(1, "leave"), ResetSlot(1), Keyframe(1)]  # no next episode
    assert core.reads() == [] and core.plan([], 0.0) is None


def test_a_command_read_for_the_previous_holder_is_not_applied(core: TickCore) -> None:
    tick(core, {1: pose([0, 0, 0], seq=1)})
    attach(core, 1, "s2")  # the slot changed hands between the read and the plan
    plan = core.plan([(1, "s1", pose([0.02, 0, 0], seq=9))], 0.0)
    assert plan is not None and plan.commands == [None]
    assert core.seqs[1] == -1


def test_bad_control_messages_do_nothing(core: TickCore) -> None:
    assert ControlMessage.from_fields({b"op": b"attach", b"slot": b"x", b"session": b"s"}) is None
    assert ControlMessage.from_fields({b"op": b"explode", b"slot": b"1", b"session": b"s1"}) is None
    assert core.control(op("attach", 9, "s")) == []  # no such slot
    assert core.control(op("keyframe", 1, "s2")) == []  # not the holder's
    assert core.control(op("keyframe", 1, "s1")) == [Keyframe(1)]


def test_pair_and_unpair_are_episode_events_of_the_holder_only(core: TickCore) -> None:
    paired = op("pair", 1, "s1", arm="left", user="ada", device="phone")
    assert paired.fields()["arm"] == "left"
    assert core.control(paired) == [EpisodeEvent(1, "pair", "left", "ada", "phone")]
    assert core.control(op("unpair", 1, "s1", arm="left")) == [EpisodeEvent(1, "unpair", "left", "", "")]
    assert core.control(op("pair", 1, "s2", arm="left")) == []  # not the holder's
    assert core.control(op("pair", 7, "s1", arm="left")) == []  # no such slot
    assert core.reads() == [(1, "s1")] and core.table.slots[1].episode == 0  # the episode goes on


def test_a_newly_paired_devices_low_seqs_are_not_stale(core: TickCore) -> None:
    """The first device's seq was 50; the paired device counts from 1 on the same arm."""
    tick(core, {1: pose([0, 0, 0], seq=50)})
    assert core.seqs[1] == 50
    core.control(op("pair", 1, "s1", arm="main"))
    tick(core, {1: pose([0.01, 0, 0], seq=1)})
    assert core.seqs[1] == 1
    tick(core, {1: pose([0.01, 0, 0], seq=0)})  # still stale within one device
    assert core.seqs[1] == 1
    core.control(op("pair", 1, "s1", arm="ghost"))  # an arm the task lacks: nothing reset
    assert core.seqs[1] == 1


def test_detach_all_on_reregistration(core: TickCore) -> None:
    attach(core, 3, "s3")
    assert core.detach_all() == [
        EndEpisode(1, "worker_reaped"),
        ResetSlot(1),
        EndEpisode(3, "worker_reaped"),
        ResetSlot(3),
    ]
    assert core.used == 0


# ---------------------------------------------------------------- reset and episode end
def test_reset_abandons_the_episode_and_puts_the_robot_home(core: TickCore) -> None:
    for k in range(3):
        _, [state] = tick(core, {1: pose([0.02 * k, 0, 0], seq=k)})
    assert state["step"] == 3 and ee(state)[0] == pytest.approx(E0[0] + 0.04)
    effects = core.control(op("reset", 1, "s1"))
    assert effects == [
        EndEpisode(1, "reset"),
        ResetSlot(1),
        Keyframe(1),
        StartEpisode(1, "s1", "ada", "phone", 1),
    ]
    carry_out(core, effects)
    _, [state] = tick(core, {1: pose([0.04, 0, 0], seq=3)})
    # Back home, step counting restarts, and the held pose re-anchors instead of jumping.
    assert state["episode"] == 1 and state["step"] == 1
    assert ee(state) == pytest.approx(E0)


def test_episode_end_carries_the_operators_verdict(core: TickCore) -> None:
    tick(core, {1: pose([0, 0, 0], seq=0)})
    effects = core.control(op("end", 1, "s1", operator_success="1"))
    assert effects[0] == EndEpisode(1, "end", "1")
    assert effects[-1] == StartEpisode(1, "s1", "ada", "phone", 1)
    carry_out(core, effects)
    _, [state] = tick(core, {})
    assert state["episode"] == 1 and state["step"] == 1 and state["seq"] == -1


def test_discard_ends_the_episode_as_discard_and_starts_the_next(core: TickCore) -> None:
    """The recorder then drops it (dataset/keep.py): the tick core only says why it ended."""
    tick(core, {1: pose([0.02, 0, 0], seq=0)})
    effects = core.control(op("discard", 1, "s1"))
    assert effects == [
        EndEpisode(1, "discard"),
        ResetSlot(1),
        Keyframe(1),
        StartEpisode(1, "s1", "ada", "phone", 1),
    ]
    assert core.control(op("discard", 1, "someone-else")) == []  # not their slot


# ---------------------------------------------------------------- commands
def test_stale_seq_is_ignored(core: TickCore) -> None:
    tick(core, {1: pose([0.0, 0, 0], seq=5)})
    _, [state] = tick(core, {1: pose([0.02, 0, 0], seq=6, t=10.0)})
    out, [stale] = tick(core, {1: pose([-0.04, 0, 0], seq=4, t=20.0)})
    assert stale["seq"] == 6 and stale["t_sent"] == 10.0  # still the newest command applied
    assert ee(stale) == pytest.approx(ee(state))  # the older pose did not pull the arm back
    assert out.records is not None
    applied = out.records.commands[0]
    assert applied is not None and applied.seq == 6
    assert out.records.raw[0, 0] == pytest.approx(0.02)  # the raw row is that command's, as received
    _, [same] = tick(core, {1: pose([0.04, 0, 0], seq=6)})  # an equal seq (gripper change) applies
    assert same["seq"] == 6 and ee(same)[0] == pytest.approx(E0[0] + 0.04)


def test_deadman_stops_a_twist_that_is_not_renewed(core: TickCore) -> None:
    v = [0.2, 0.0, 0.0]  # 1 cm per tick
    _, [a] = tick(core, {1: twist(v, seq=1, t_recv=1000.0)}, now_ms=1000.0)
    _, [b] = tick(core, {1: twist(v, seq=1, t_recv=1000.0)}, now_ms=1000.0 + DEADMAN_MS - 1)
    assert ee(b)[0] == pytest.approx(ee(a)[0] + 0.01)
    _, [c] = tick(core, {1: twist(v, seq=1, t_recv=1000.0)}, now_ms=1000.0 + DEADMAN_MS + 1)
    assert ee(c) == pytest.approx(ee(b))  # the latest command is too old: the arm holds
    _, [d] = tick(core, {1: twist(v, seq=2, t_recv=1400.0)}, now_ms=1400.0)
    assert ee(d)[0] == pytest.approx(ee(c)[0] + 0.01)


def test_clutch_reanchors_on_every_engage(core: TickCore) -> None:
    _, [a] = tick(core, {1: pose([0.3, 0.3, 0.3], seq=1)})
    assert ee(a) == pytest.approx(E0)  # engaging anchors: the device's own origin does not matter
    _, [b] = tick(core, {1: pose([0.32, 0.3, 0.3], seq=2)})
    assert ee(b) == pytest.approx(E0 + np.array([0.02, 0, 0]))
    tick(core, {1: pose([0.8, 0.3, 0.3], seq=3, engaged=False)})  # clutch out: re-centre the device
    _, [c] = tick(core, {1: pose([0.8, 0.3, 0.3], seq=4)})
    assert ee(c) == pytest.approx(ee(b))  # re-engaged far away: no jump
    _, [d] = tick(core, {1: pose([0.8, 0.33, 0.3], seq=5)})
    assert ee(d) == pytest.approx(ee(b) + np.array([0, 0.03, 0]))


def test_cutoff_holds_until_the_clutch_is_released_and_reengaged(core: TickCore) -> None:
    tick(core, {1: pose([0.0, 0, 0], seq=1)})
    _, [cut] = tick(core, {1: pose([0.5, 0, 0], seq=2)})  # a dropped phone: 50 cm in one tick
    assert cut["cutoff"] is True and ee(cut) == pytest.approx(E0)
    _, [held] = tick(core, {1: pose([0.52, 0, 0], seq=3)})
    assert held["cutoff"] is True and ee(held) == pytest.approx(E0)
    _, [released] = tick(core, {1: pose([0.52, 0, 0], seq=4, engaged=False)})
    assert released["cutoff"] is False
    tick(core, {1: pose([0.52, 0, 0], seq=5)})
    _, [moving] = tick(core, {1: pose([0.54, 0, 0], seq=6)})
    assert moving["cutoff"] is False and ee(moving) == pytest.approx(E0 + np.array([0.02, 0, 0]))


def test_records_carry_the_command_times_in_seconds(core: TickCore) -> None:
    out, _ = tick(core, {})
    assert out.records is not None
    assert all(math.isnan(t) for t in out.records.times[0, :2])  # no command yet
    assert np.isnan(out.records.raw).all() and out.records.raw.shape == (1, RAW_ACTION_DIM)
    out, _ = tick(core, {1: pose([0, 0, 0], seq=1, t=2000.0)}, now_ms=2500.0)
    assert out.records is not None and out.records.slots == [1]
    assert out.records.times[0].tolist() == [2.0, 2.0, 2.501]
    assert out.records.actions.shape == (1, 7)
    silent = TickCore(Limits(), 2, "w", recording=False)
    attach(silent, 0, "s")
    assert tick(silent, {})[0].records is None


def test_video_skips_fenced_sessions_and_sweeps_are_periodic(core: TickCore) -> None:
    attach(core, 2, "s2")
    plan = core.plan([(1, "s1", pose([0, 0, 0], seq=7))], 0.0)
    assert core.video_slots(plan, {"s2"}) == [(1, "s1", 7)]
    assert core.video_slots(None, set()) == []
    sweeps = [core.end_tick() for _ in range(2 * SWEEP_TICKS)]
    assert sum(sweeps) == 2


# ---------------------------------------------------------------- drain
def test_drain_ends_when_the_last_session_leaves_or_the_grace_runs_out() -> None:
    d = Drain(grace_s=60.0)
    assert not d.done(0.0, used=0)  # not draining: never done
    assert d.start(10.0) and not d.start(11.0)  # told once
    assert not d.done(20.0, used=2)
    assert d.done(20.0, used=0)
    assert d.done(70.0, used=2)


def test_records_carry_the_commanded_target_in_xyzw(core: TickCore) -> None:
    tick(core, {1: pose([0.5, 0, 0], seq=1)})
    out, _ = tick(core, {1: pose([0.51, 0, 0], seq=2)})
    assert out.records is not None
    target = out.records.target
    assert target["pos"][0] == pytest.approx(core.applied_pos[1])  # what the action commanded
    wxyz = core.applied_quat[1]
    assert target["quat"][0] == pytest.approx([wxyz[1], wxyz[2], wxyz[3], wxyz[0]])  # robosuite order
    assert target["gripper"].shape == (1, 1)

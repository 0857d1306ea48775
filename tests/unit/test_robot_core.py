"""The robot worker's pure core and tracker: every safety gate, without a driver, Redis or clock."""

from __future__ import annotations

import math
from dataclasses import replace

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis.strategies import floats as st_floats
from hypothesis.strategies import integers as st_integers
from hypothesis.strategies import lists as st_lists
from hypothesis.strategies import tuples as st_tuples

from protocol.messages import Pose, SessionCommand, Twist
from worker.robot.core import (
    RECOVER_GRACE_MS,
    STALE_STATE_MS,
    Faulted,
    FinishEpisode,
    Keyframe,
    MoveTo,
    Publish,
    RecordStep,
    Recover,
    RobotCore,
    SetGripper,
    StartEpisode,
    Stop,
    SweepJournals,
    TickInput,
)
from worker.robot.driver import RobotReading
from worker.robot.limits import RobotLimits, Tracker
from worker.tick import SWEEP_TICKS

LIM = RobotLimits()
T0 = 1_800_000_000_000.0
DT_MS = 1000.0 / LIM.hz
HOME = np.array([0.5, 0.0, 0.4])
DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # gripper pointing down (w, x, y, z)


def reading(
    pos: np.ndarray = HOME, mode: str = "move", errors: tuple[str, ...] = (), t: float = 12.5
) -> RobotReading:
    return RobotReading(
        q=(0.0,) * 7,
        dq=(0.0,) * 7,
        ee_pos=np.asarray(pos, dtype=float),
        ee_quat=DOWN,
        gripper_width=0.08,
        mode=mode,
        robot_time_s=t,
        errors=errors,
    )


def pose(
    seq: int, p: list[float], t_recv: float, engaged: bool = True, closed: bool = False
) -> SessionCommand:
    return SessionCommand(
        seq=seq,
        t_sent=t_recv - 5,
        t_recv=t_recv,
        mode="pose",
        pose=Pose(p=p, q=[1.0, 0.0, 0.0, 0.0]),
        engaged=engaged,
        gripper_closed=closed,
    )


def of(effects: list, kind: type) -> list:
    return [e for e in effects if isinstance(e, kind)]


def state(effects: list) -> dict:
    """The published state as the client reads it (its JSON)."""
    (pub,) = of(effects, Publish)
    return msgspec.json.decode(msgspec.json.encode(pub.message))


class Station:
    """A core with an attached session, driven tick by tick with a simple arm that reaches its target.

    Every reading carries the arm's clock, `clock` (s), which runs with the worker's unless `frozen`."""

    def __init__(self, limits: RobotLimits = LIM) -> None:
        self.core = RobotCore(limits, "robot-1")
        self.now = T0
        self.arm = HOME.copy()
        self.seq = 0
        self.clock, self.frozen = 12.5, False
        out = self.tick(
            control=[{"op": "attach", "slot": "0", "session": "s1", "user": "u", "device": "phone"}]
        )
        assert of(out, StartEpisode) == [StartEpisode("s1", "u", "phone", 0)]

    def tick(self, command: SessionCommand | None = None, **kw: object) -> list:
        given = kw.pop("reading", None)
        r = given if isinstance(given, RobotReading) else reading(self.arm)
        inp = TickInput(now_ms=self.now, reading=replace(r, robot_time_s=self.clock), command=command)
        out = self.core.step(replace(inp, **kw))  # type: ignore[arg-type]
        for move in of(out, MoveTo):
            self.arm = move.pos.copy()
        self.now += DT_MS
        if not self.frozen:
            self.clock += DT_MS / 1000.0
        return out

    def pose(self, p: list[float], **kw: object) -> list:
        self.seq += 1
        return self.tick(pose(self.seq, p, self.now), **kw)


def test_no_command_yet_holds_and_publishes_why() -> None:
    st = Station()
    out = st.tick()
    assert not of(out, MoveTo)
    assert state(out)["hold"] == "no_command" and state(out)["seq"] == -1


def test_pose_commands_move_the_arm_by_the_device_motion() -> None:
    st = Station()
    for i in range(60):
        out = st.pose([min(0.1, 0.005 * i), 0.0, 0.0])
        assert of(out, MoveTo), f"tick {i} moved nothing: {state(out)['hold']}"
    assert np.allclose(st.arm, HOME + np.array([0.1, 0.0, 0.0]), atol=1e-3)
    assert state(out)["hold"] is None and state(out)["seq"] == st.seq
    # the arm's own clock goes to the operator
    assert state(out)["robot"]["time"] == pytest.approx(st.clock - DT_MS / 1000.0)


def test_speed_and_acceleration_stay_within_the_limits() -> None:
    st = Station()
    positions = [st.arm.copy()]
    for _ in range(40):
        st.pose([0.3, 0.0, 0.0])  # far away: the arm accelerates, cruises, brakes
        positions.append(st.arm.copy())
    v = np.diff(np.array(positions), axis=0) / LIM.dt
    a = np.diff(v, axis=0) / LIM.dt
    assert np.linalg.norm(v, axis=1).max() <= LIM.max_lin_speed + 1e-9
    assert np.linalg.norm(a, axis=1).max() <= LIM.max_lin_accel + 1e-9
    assert np.linalg.norm(v[0]) < LIM.max_lin_speed  # it did not jump to full speed


def test_the_workspace_box_holds_in_the_robot_frame() -> None:
    st = Station()
    for i in range(120):
        out = st.pose([0.0, 0.0, min(0.5, 0.01 * i)])  # 0.9 m up: far above the box
    assert st.arm[2] == pytest.approx(LIM.workspace_max[2])
    assert state(out)["clamped"] is True


def test_a_three_times_jump_trips_the_cut_off_and_reengaging_clears_it() -> None:
    st = Station()
    st.pose([0.0, 0.0, 0.0])
    st.pose([0.001, 0.0, 0.0])
    jump = 3.5 * LIM.max_lin_speed * LIM.dt
    out = st.pose([0.001 + jump, 0.0, 0.0])
    assert state(out)["cutoff"] is True and state(out)["hold"] == "cutoff"
    held = st.arm.copy()
    for _ in range(10):
        out = st.pose([0.001 + jump + 0.01, 0.0, 0.0])
    assert np.allclose(st.arm, held, atol=1e-3), "a cut-off arm must not follow the device"
    st.seq += 1
    out = st.tick(pose(st.seq, [0.0, 0.0, 0.0], st.now, engaged=False))  # clutch released
    assert state(out)["cutoff"] is False


def test_a_jump_just_below_three_times_does_not_trip() -> None:
    st = Station()
    st.pose([0.0, 0.0, 0.0])
    out = st.pose([2.9 * LIM.max_lin_speed * LIM.dt, 0.0, 0.0])
    assert state(out)["cutoff"] is False


def test_silence_holds_the_arm_after_the_stale_window() -> None:
    st = Station()
    cmd = None
    for i in range(10):
        st.seq += 1
        cmd = pose(st.seq, [0.01 * i, 0.0, 0.0], st.now)
        st.tick(cmd)
    # The same command again (nothing new from the gateway) for longer than the window: hold.
    ticks_to_stale = math.ceil(LIM.stale_command_ms / DT_MS)
    for _ in range(ticks_to_stale):
        st.tick(cmd)
    out = st.tick(cmd)
    assert state(out)["hold"] == "stale_command" and not of(out, MoveTo)
    held = st.arm.copy()
    for _ in range(20):
        out = st.tick(cmd)
    assert np.array_equal(st.arm, held)
    out = st.pose([0.09, 0.0, 0.0])  # a new command resumes control
    assert state(out)["hold"] is None and of(out, MoveTo)


def _moving_then(st: Station, hold: str, lag: np.ndarray) -> tuple[list, RobotReading]:
    """Drive the arm forward, then enter `hold` while the real arm lags its target by `lag`."""
    for i in range(10):
        out = st.pose([0.005 * i, 0.0, 0.0])
        assert of(out, MoveTo)
    behind = reading(st.arm - lag)
    if hold == "stale_command":
        last = pose(st.seq, [0.045, 0.0, 0.0], st.now - DT_MS)
        for _ in range(math.ceil(LIM.stale_command_ms / DT_MS) + 1):
            out = st.tick(last, reading=behind)
            if state(out)["hold"] == hold:
                break
    elif hold == "stale_video":
        out = st.pose([0.05, 0.0, 0.0], reading=behind, video_ms=st.now - LIM.stale_video_ms - 1)
    elif hold == "link_lost":
        out = st.pose([0.05, 0.0, 0.0], reading=behind, link_ok=False)
    else:  # cutoff: a 3.5x jump
        out = st.pose([0.045 + 3.5 * LIM.max_lin_speed * LIM.dt, 0.0, 0.0], reading=behind)
    return out, behind


@pytest.mark.parametrize("hold", ["stale_command", "stale_video", "link_lost", "cutoff"])
def test_a_hold_stops_the_arm_where_it_is_not_at_its_last_target(hold: str) -> None:
    st = Station()
    lag = np.array([0.02, 0.0, 0.0])  # franky-sim's arm trails its target by ~2 cm at speed
    out, behind = _moving_then(st, hold, lag)
    assert of(out, Stop) == [Stop(hold)] and not of(out, MoveTo)
    if hold != "link_lost":  # nothing is published without Redis
        assert state(out)["hold"] == hold
        assert np.allclose(state(out)["robot"]["target"]["p"], behind.ee_pos, atol=1e-5)
    again = {
        "stale_command": {},
        "stale_video": {"video_ms": 0.0},
        "link_lost": {"link_ok": False},
        "cutoff": {"command": pose(st.seq, [0.2, 0.0, 0.0], st.now)},
    }[hold]
    out = st.tick(reading=behind, **again)  # held on: one stop is enough
    assert not of(out, Stop) and not of(out, MoveTo)


def test_control_resumes_after_a_hold_from_where_the_arm_stopped() -> None:
    st = Station()
    _, behind = _moving_then(st, "stale_command", np.array([0.02, 0.0, 0.0]))
    out = st.pose([0.05, 0.0, 0.0], reading=behind)
    (move,) = of(out, MoveTo)
    step = LIM.max_lin_accel * LIM.dt * LIM.dt  # from rest: one cycle of bounded acceleration
    assert np.linalg.norm(move.pos - behind.ee_pos) <= step + 1e-9


def test_leaving_while_the_arm_moves_stops_it() -> None:
    st = Station()
    for i in range(5):
        st.pose([0.005 * i, 0.0, 0.0])
    out = st.tick(control=[{"op": "detach", "slot": "0", "session": "s1"}])
    assert of(out, Stop) == [Stop("no_session")]
    assert not of(st.tick(), Stop)


def test_staleness_is_measured_on_the_workers_clock_not_the_gateways() -> None:
    st = Station()
    for _ in range(5):  # the gateway's clock is 10 s behind: every command is still new to us
        st.seq += 1
        out = st.tick(pose(st.seq, [0.0, 0.0, 0.0], st.now - 10_000))
    assert state(out)["hold"] is None


def test_stale_video_locks_control_out_until_frames_resume() -> None:
    st = Station()
    out = st.pose([0.0, 0.0, 0.0], video_ms=st.now - 10)
    assert state(out)["hold"] is None
    frozen = st.now - LIM.stale_video_ms - 1
    out = st.pose([0.02, 0.0, 0.0], video_ms=frozen)
    assert state(out)["hold"] == "stale_video" and not of(out, MoveTo)
    out = st.pose([0.02, 0.0, 0.0], video_ms=st.now)
    assert state(out)["hold"] is None and of(out, MoveTo)


def seen(seq: int, p: list[float], t_recv: float, frame: int | None) -> SessionCommand:
    return msgspec.structs.replace(pose(seq, p, t_recv), frame=frame)


def test_the_operators_video_must_be_fresh_too_when_the_client_reports_it() -> None:
    st = Station()
    fresh = st.now  # the camera keeps capturing: only the operator's picture is in question
    st.pose([0.0, 0.0, 0.0], video_ms=fresh)
    shown = st.core.tick  # the tick the shell stamped on the newest published frame
    st.seq += 1
    out = st.tick(seen(st.seq, [0.0, 0.0, 0.0], st.now, shown), video_ms=st.now)
    assert state(out)["hold"] is None and of(out, MoveTo)
    # The operator's video freezes on that frame while commands keep coming: held after the window.
    for _ in range(math.ceil(LIM.stale_video_ms / DT_MS) + 1):
        st.seq += 1
        out = st.tick(seen(st.seq, [0.01, 0.0, 0.0], st.now, shown), video_ms=st.now)
    assert state(out)["hold"] == "stale_video" and not of(out, MoveTo)
    # It plays again: the newest frame it reports is fresh.
    st.seq += 1
    out = st.tick(seen(st.seq, [0.01, 0.0, 0.0], st.now, st.core.tick), video_ms=st.now)
    assert state(out)["hold"] is None and of(out, MoveTo)


@pytest.mark.parametrize("frame", [-1, 10**9])
def test_no_picture_yet_or_a_frame_never_published_holds(frame: int) -> None:
    st = Station()
    st.seq += 1
    out = st.tick(seen(st.seq, [0.0, 0.0, 0.0], st.now, frame), video_ms=st.now)
    assert state(out)["hold"] == "stale_video"


def test_a_client_that_reports_no_frame_or_a_station_without_camera_is_not_held_for_it() -> None:
    st = Station()
    st.seq += 1
    out = st.tick(seen(st.seq, [0.0, 0.0, 0.0], st.now, None), video_ms=st.now)  # a scripted client
    assert state(out)["hold"] is None
    st.seq += 1
    out = st.tick(seen(st.seq, [0.0, 0.0, 0.0], st.now, -1))  # no camera on this station
    assert state(out)["hold"] is None


def test_estop_is_applied_first_and_stops_the_arm_in_the_same_cycle() -> None:
    st = Station()
    for i in range(5):
        st.pose([0.01 * i, 0.0, 0.0])
    st.seq += 1
    out = st.tick(
        pose(st.seq, [0.1, 0, 0], st.now),
        control=[{"op": "end", "slot": "0", "session": "s1"}, {"op": "estop", "slot": "0", "session": "s1"}],
    )
    assert isinstance(out[0], Stop) and out[0].reason == "estop"
    assert not of(out, MoveTo)
    assert state(out)["estop"] is True and state(out)["recover"] == "send reset"
    for _ in range(10):  # commands are ignored while stopped
        out = st.pose([0.2, 0.0, 0.0])
        assert not of(out, MoveTo) and not of(out, Stop)  # one stop, then it stays stopped
        assert state(out)["hold"] == "estop"


def test_a_reset_sent_before_the_estop_in_the_same_cycle_does_not_clear_it() -> None:
    st = Station()
    st.pose([0.0, 0.0, 0.0])
    out = st.tick(control=[{"op": "reset", "slot": "0", "session": "s1"}, {"op": "estop"}])
    assert of(out, Stop) and st.core.estop
    out = st.tick(control=[{"op": "reset", "slot": "0", "session": "s1"}])
    assert not st.core.estop and of(out, FinishEpisode) == [FinishEpisode("reset")]
    assert of(out, StartEpisode)[0].episode == 2
    out = st.pose([0.0, 0.0, 0.0])
    assert of(out, MoveTo) and state(out)["hold"] is None


def test_estop_without_a_session_still_stops_the_arm() -> None:
    core = RobotCore(LIM)
    out = core.step(TickInput(now_ms=T0, reading=reading(), control=[{"op": "estop"}]))
    assert of(out, Stop) and not of(out, Publish)


def test_a_reflex_is_reported_with_its_recovery_and_recovered_by_reset() -> None:
    st = Station()
    st.pose([0.0, 0.0, 0.0])
    reflex = reading(st.arm, mode="reflex", errors=("cartesian_reflex",))
    out = st.pose([0.01, 0.0, 0.0], reading=reflex)
    s = state(out)
    assert s["hold"] == "fault" and s["fault"]["errors"] == ["cartesian_reflex"]
    assert s["fault"]["recover"] == "send reset" and s["robot"]["mode"] == "reflex"
    assert not of(out, MoveTo)
    out = st.tick(reading=reflex, control=[{"op": "reset", "slot": "0", "session": "s1"}])
    assert of(out, Recover) == [Recover(reconnect=False)]  # the connection is fine: recover in place
    out = st.pose([0.0, 0.0, 0.0], reading=reflex)  # the arm's state may lag the recovery a little
    assert "recovery_failed" not in state(out)["fault"] and not of(out, MoveTo)
    st.now += RECOVER_GRACE_MS
    out = st.pose([0.0, 0.0, 0.0], reading=reflex)  # the recovery did not take
    assert state(out)["fault"]["recovery_failed"] is True and not of(out, MoveTo)
    out = st.pose([0.0, 0.0, 0.0], reading=reading(st.arm))  # clean again, but no reset since
    assert state(out)["hold"] == "fault"
    out = st.tick(control=[{"op": "reset", "slot": "0", "session": "s1"}])
    assert of(out, Recover)
    out = st.pose([0.0, 0.0, 0.0])
    assert state(out)["fault"] is None and state(out)["hold"] is None and of(out, MoveTo)


def test_a_lost_driver_connection_is_a_fault() -> None:
    st = Station()
    st.pose([0.0, 0.0, 0.0])
    out = st.pose([0.0, 0.0, 0.0], reading=reading(st.arm, mode="disconnected"))
    assert state(out)["hold"] == "fault"
    out = st.tick(
        reading=reading(st.arm, mode="disconnected"), control=[{"op": "reset", "slot": "0", "session": "s1"}]
    )
    assert of(out, Recover) == [Recover(reconnect=True)]  # a lost connection is recovered on a new one


def test_redis_lost_holds_records_and_publishes_nothing() -> None:
    st = Station()
    st.pose([0.0, 0.0, 0.0])
    st.seq += 1
    out = st.tick(pose(st.seq, [0.05, 0.0, 0.0], st.now), link_ok=False)
    assert not of(out, MoveTo) and not of(out, Publish)
    (rec,) = of(out, RecordStep)
    assert rec.obs["hold"][0] != 0  # the hold is in the data


def test_every_attached_cycle_is_recorded_with_the_robots_time() -> None:
    st = Station()
    clock = st.clock
    out = st.pose([0.0, 0.0, 0.0])
    (rec,) = of(out, RecordStep)
    assert rec.obs["robot_time"][0] == clock
    assert rec.action.shape == (8,) and rec.state.shape == (7 + 7 + 3 + 4 + 1,)
    assert rec.times[1] == pytest.approx((st.now - DT_MS) / 1000.0)


def test_gripper_commands_are_sent_once_per_change_and_rebase_never_opens_it() -> None:
    st = Station()
    st.seq += 1
    out = st.tick(pose(st.seq, [0, 0, 0], st.now, closed=True))
    assert of(out, SetGripper) == [SetGripper(True)]
    st.seq += 1
    out = st.tick(pose(st.seq, [0, 0, 0], st.now, closed=True))
    assert not of(out, SetGripper)
    st.tick(control=[{"op": "end", "slot": "0", "session": "s1"}])
    assert st.core.controller.gripper[0] == 1.0


def test_detach_finishes_the_episode_and_stops_publishing() -> None:
    st = Station()
    st.pose([0.0, 0.0, 0.0])
    out = st.tick(control=[{"op": "detach", "slot": "0", "session": "s1"}])
    assert of(out, FinishEpisode) == [FinishEpisode("leave")]
    assert not of(out, Publish) and not of(out, MoveTo)


def test_messages_for_another_session_or_slot_are_ignored() -> None:
    st = Station()
    out = st.tick(control=[{"op": "reset", "slot": "0", "session": "other"}, {"op": "end", "slot": "x"}])
    assert not of(out, FinishEpisode)
    out = st.tick(control=[{"op": "keyframe", "slot": "0", "session": "s1"}])
    assert of(out, Keyframe)


# ---------------------------------------------------------------- tracker and limits


@pytest.mark.parametrize("distance", [0.001, 0.02, 0.0137, 0.25])
def test_the_tracker_stops_on_its_target_without_overshoot(distance: float) -> None:
    tr = Tracker(LIM)
    tr.reset(HOME, DOWN)
    goal = HOME + np.array([0.0, distance, 0.0])
    xs = [tr.step(goal, DOWN)[0][1] for _ in range(200)]
    assert xs[-1] == pytest.approx(goal[1], abs=1e-9)
    assert max(xs) <= goal[1] + 1e-9


def test_the_tracker_bounds_rotation_speed() -> None:
    tr = Tracker(LIM)
    tr.reset(HOME, [1.0, 0.0, 0.0, 0.0])
    target = np.array([math.cos(1.0), 0.0, 0.0, math.sin(1.0)])  # 2 rad about z
    prev = tr.quat.copy()
    for _ in range(100):
        _, q = tr.step(HOME, target)
        angle = 2 * math.acos(min(1.0, abs(float(np.dot(q, prev)))))
        assert angle <= LIM.max_ang_speed * LIM.dt + 1e-9
        prev = q
    assert abs(float(np.dot(prev, target))) == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize(
    "bad",
    [
        {"workspace_min": (1.0, 0.0, 0.0), "workspace_max": (0.5, 1.0, 1.0)},
        {"max_lin_speed": 0.0},
        {"max_lin_accel": float("nan")},
        {"hz": -1.0},
    ],
)
def test_invalid_limits_are_refused(bad: dict) -> None:
    with pytest.raises(ValueError):
        RobotLimits(**bad)


def test_twist_commands_integrate_in_the_robot_frame() -> None:
    st = Station()
    for _ in range(40):
        st.seq += 1
        cmd = SessionCommand(
            seq=st.seq,
            t_sent=st.now,
            t_recv=st.now,
            mode="twist",
            twist=Twist(v=[0.0, 0.1, 0.0], w=[0, 0, 0]),
        )
        out = st.tick(cmd)
    assert state(out)["hold"] is None
    assert st.arm[1] > 0.1 and abs(st.arm[0] - HOME[0]) < 1e-6


@settings(max_examples=60, deadline=None)
@given(
    st_lists(
        st_tuples(st_floats(-1.0, 1.0), st_floats(-1.0, 1.0), st_floats(-1.0, 1.0), st_integers(1, 15)),
        min_size=1,
        max_size=8,
    )
)
def test_the_tracker_keeps_every_limit_whatever_the_targets(targets: list) -> None:
    tr = Tracker(LIM)
    tr.reset(HOME, DOWN)
    lo, hi = np.array(LIM.workspace_min), np.array(LIM.workspace_max)
    prev_p, prev_v, prev_inside = tr.pos.copy(), np.zeros(3), True
    for x, y, z, ticks in targets:
        for _ in range(ticks):
            p, _ = tr.step(HOME + np.array([x, y, z]), DOWN)
            v = (p - prev_p) / LIM.dt
            assert np.all(p >= lo - 1e-12) and np.all(p <= hi + 1e-12)
            assert np.linalg.norm(v) <= LIM.max_lin_speed + 1e-9
            # A wall stops an axis at once (that is the box winning over the acceleration bound).
            inside = bool(np.all((p > lo + 1e-9) & (p < hi - 1e-9)))
            if inside and prev_inside:
                assert np.linalg.norm(v - prev_v) <= LIM.max_lin_accel * LIM.dt + 1e-9
            prev_p, prev_v, prev_inside = p, v, inside


def test_a_reaped_worker_finishes_the_episode_and_drops_the_session() -> None:
    st = Station()
    st.pose([0.0, 0.0, 0.0])
    assert of(st.core.detach_all(reading()), FinishEpisode) == [FinishEpisode("worker_reaped")]
    assert st.core.session == "" and not of(st.pose([0.0, 0.0, 0.0]), Publish)


def test_an_episode_counts_as_moved_only_once_the_operator_moves_the_arm_or_the_gripper() -> None:
    """The station records absolute targets, so the recorder cannot tell an idle episode from its
    actions: the core says (RecordStep.moved), and an idle reset/leave episode is no demo."""
    st = Station()
    for _ in range(5):  # engaged, but holding the device still
        (rec,) = of(st.pose([0.0, 0.0, 0.0]), RecordStep)
        assert not rec.moved
    for i in range(10):
        (rec,) = of(st.pose([0.002 * (i + 1), 0.0, 0.0]), RecordStep)
    assert rec.moved
    st.tick(control=[{"op": "reset", "slot": "0", "session": "s1"}])
    (rec,) = of(st.pose([0.02, 0.0, 0.0]), RecordStep)
    assert not rec.moved  # a new episode starts unmoved, from where the arm is
    st.seq += 1
    (rec,) = of(st.tick(pose(st.seq, [0.02, 0.0, 0.0], st.now, closed=True)), RecordStep)
    assert rec.moved  # closing the gripper is a command too


def test_leftover_journals_are_swept_every_sweep_period_attached_or_not() -> None:
    """An episode whose upload failed keeps its journal; the station retries it as a simulation worker
    does (every SWEEP_TICKS cycles), whether or not an operator is attached."""
    st = Station()  # one cycle (the attach) so far
    swept = [st.core.tick for _ in range(2 * SWEEP_TICKS) if of(st.pose([0.0, 0.0, 0.0]), SweepJournals)]
    assert swept == [SWEEP_TICKS, 2 * SWEEP_TICKS]
    st.tick(control=[{"op": "detach", "slot": "0", "session": "s1"}])
    idle = [st.core.tick for _ in range(SWEEP_TICKS) if of(st.tick(), SweepJournals)]
    assert idle == [3 * SWEEP_TICKS]


# ---------------------------------------------------------------- a frozen state (its clock stands still)


def _freeze(st: Station) -> tuple[float, list]:
    """Drive the arm, then freeze its clock; returns the clock it stands at and the cycles, while the
    operator keeps commanding, up to and including the one that latched the fault."""
    for i in range(10):
        assert of(st.pose([0.002 * i, 0.0, 0.0]), MoveTo)
    st.frozen = True
    frozen_at, since = st.clock, st.now  # this cycle's reading is the last one whose clock moved
    outs = []
    while not outs or not state(outs[-1])["fault"]:
        assert st.now - since <= STALE_STATE_MS, "no fault after the stale window"
        outs.append(st.pose([0.02, 0.0, 0.0]))
    assert st.now - DT_MS - since == pytest.approx(STALE_STATE_MS)
    return frozen_at, outs


def test_a_frozen_clock_faults_after_the_stale_window_and_not_before() -> None:
    st = Station()
    frozen_at, outs = _freeze(st)
    for out in outs[:-1]:  # under the window: control as usual
        assert state(out)["hold"] is None and of(out, MoveTo) and not of(out, Faulted)
    out = outs[-1]
    assert isinstance(out[0], Stop) and out[0].reason == "stale_state"  # no reflex stopped this arm
    assert not of(out, MoveTo) and len(of(out, Faulted)) == 1
    s = state(out)
    fault = s["fault"]
    assert s["hold"] == "fault" and s["recover"] == "send reset"
    assert fault["mode"] == "stale_state" and fault["errors"] == ["stale_state"]
    assert fault["recover"] == "send reset" and "recovery_failed" not in fault
    assert f"{frozen_at:.3f} s" in fault["message"] and "0.5 s" in fault["message"]
    for _ in range(20):  # latched: one stop, one Faulted, no motion while the operator pushes on
        out = st.pose([0.03, 0.0, 0.0])
        assert state(out)["hold"] == "fault" and not of(out, MoveTo)
        assert not of(out, Stop) and not of(out, Faulted)


def test_reset_reconnects_and_the_fault_clears_once_the_clock_moves_again() -> None:
    st = Station()
    _freeze(st)
    out = st.tick(control=[{"op": "reset", "slot": "0", "session": "s1"}])
    assert of(out, Recover) == [Recover(reconnect=True)]
    out = st.pose([0.0, 0.0, 0.0])  # the clock has not moved yet: still held, not failed yet
    assert state(out)["fault"]["mode"] == "stale_state" and not of(out, MoveTo)
    assert "recovery_failed" not in state(out)["fault"]
    st.frozen = False
    st.tick()  # the recovered connection's first reading: the clock moved
    out = st.pose([0.0, 0.0, 0.0])
    assert state(out)["fault"] is None and state(out)["hold"] is None and state(out)["recover"] is None
    for i in range(20):  # control resumes from where the arm is
        out = st.pose([0.002 * i, 0.0, 0.0])
        assert of(out, MoveTo) and state(out)["hold"] is None
    assert st.arm[0] > HOME[0] + 0.01


def test_a_recovery_that_leaves_the_clock_frozen_is_reported_as_failed() -> None:
    st = Station()
    frozen_at, _ = _freeze(st)
    st.tick(control=[{"op": "reset", "slot": "0", "session": "s1"}])
    st.now += RECOVER_GRACE_MS
    out = st.pose([0.0, 0.0, 0.0])
    fault = state(out)["fault"]
    assert fault["mode"] == "stale_state" and fault["recovery_failed"] is True
    assert f"{frozen_at:.3f} s" in fault["message"] and not of(out, MoveTo)
    st.frozen = False
    out = st.pose([0.0, 0.0, 0.0])  # the clock moves again, but no reset since the failure
    assert state(out)["hold"] == "fault" and not of(out, MoveTo)
    out = st.tick(control=[{"op": "reset", "slot": "0", "session": "s1"}])
    assert of(out, Recover) == [Recover(reconnect=True)]  # the operator's second try
    out = st.pose([0.0, 0.0, 0.0])
    assert state(out)["fault"] is None and of(out, MoveTo)


def test_the_first_reading_a_slow_clock_or_a_late_cycle_never_fault() -> None:
    core = RobotCore(LIM)
    core.step(
        TickInput(
            now_ms=T0,
            control=[{"op": "attach", "slot": "0", "session": "s", "user": "u"}],
            reading=reading(t=0.0),
        )
    )
    now, clock = T0, 0.0
    for i in range(400):  # 20 s at 1 % of real time (franky-sim ran at 10-25 % on a loaded machine)
        now, clock = now + DT_MS, clock + 0.0005
        out = core.step(TickInput(now_ms=now, reading=reading(t=clock), command=pose(i, [0, 0, 0], now)))
        assert state(out)["fault"] is None, f"cycle {i}"
    now, clock = now + 5 * STALE_STATE_MS, clock + 0.001  # the worker's loop stalled, not the arm
    out = core.step(TickInput(now_ms=now, reading=reading(t=clock), command=pose(400, [0, 0, 0], now)))
    assert state(out)["fault"] is None
    out = core.step(
        TickInput(now_ms=now + DT_MS, reading=reading(t=0.002), command=pose(401, [0, 0, 0], now))
    )
    assert state(out)["fault"] is None  # a clock that jumps back (a new connection) moved too
    fresh = RobotCore(LIM)  # a worker's very first reading starts the count, whatever the clock says
    assert not of(fresh.step(TickInput(now_ms=T0, reading=reading(t=0.0))), Faulted)
    assert not of(fresh.step(TickInput(now_ms=T0 + STALE_STATE_MS - 1, reading=reading(t=0.0))), Faulted)
    assert of(fresh.step(TickInput(now_ms=T0 + STALE_STATE_MS, reading=reading(t=0.0))), Faulted)


def test_a_clock_frozen_with_no_operator_attached_is_shown_to_the_next_one() -> None:
    core = RobotCore(LIM)
    out = core.step(TickInput(now_ms=T0, reading=reading(t=3.0)))
    out = core.step(TickInput(now_ms=T0 + STALE_STATE_MS, reading=reading(t=3.0)))
    assert of(out, Stop) == [Stop("stale_state")] and len(of(out, Faulted)) == 1
    attach = [{"op": "attach", "slot": "0", "session": "s", "user": "u"}]
    out = core.step(TickInput(now_ms=T0 + 2 * STALE_STATE_MS, reading=reading(t=3.0), control=attach))
    assert state(out)["fault"]["mode"] == "stale_state" and state(out)["hold"] == "fault"

"""trajectory: reach-and-grasp scripts, timing noise, valid cmd messages."""

from __future__ import annotations

import math
import random

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from loadtest import trajectory as tr
from protocol.messages import Cmd, parse_client_message


def test_episode_shape() -> None:
    ep = tr.reach_and_grasp(random.Random(1))
    assert 2.0 < ep.duration < 12.0
    ts = [w.t for w in ep.waypoints]
    assert ts == sorted(ts)
    assert ep.waypoints[0].p == (0.0, 0.0, 0.0)
    closes = [w.closed for w in ep.waypoints]
    assert closes[0] is False and closes[-1] is True  # grasped and holding at the end
    assert min(w.p[2] for w in ep.waypoints) < 0 < max(w.p[2] for w in ep.waypoints)  # descend, then lift


def test_pose_is_continuous_and_clamped() -> None:
    ep = tr.reach_and_grasp(random.Random(2))
    assert tr.pose_at(ep, -1.0)[0] == (0.0, 0.0, 0.0)
    assert tr.pose_at(ep, ep.duration + 5)[0] == ep.waypoints[-1].p
    prev = tr.pose_at(ep, 0.0)[0]
    for i in range(1, 2000):
        p = tr.pose_at(ep, i * ep.duration / 2000)[0]
        assert math.dist(p, prev) < 0.01
        prev = p


def test_velocity_is_derivative_of_pose() -> None:
    ep = tr.reach_and_grasp(random.Random(3))
    h = 1e-5
    for i in range(1, 200):
        t = i * ep.duration / 200
        a, b = tr.pose_at(ep, t - h)[0], tr.pose_at(ep, t + h)[0]
        fd = [(y - x) / (2 * h) for x, y in zip(a, b, strict=True)]
        assert tr.velocity_at(ep, t) == pytest.approx(fd, abs=1e-3)


def test_speed_bounded() -> None:
    for seed in range(20):
        ep = tr.reach_and_grasp(random.Random(seed), speed=0.15)
        for i in range(400):
            v = tr.velocity_at(ep, i * ep.duration / 400)
            assert math.hypot(*v) <= 0.15 * 1.5 + 1e-9  # smoothstep peaks at 1.5x the mean speed


def test_intervals_jitter_around_the_period_and_respect_the_rate_limit() -> None:
    rng = random.Random(4)
    xs = [tr.next_interval(rng, 20.0) for _ in range(20000)]
    assert min(xs) >= tr.MIN_INTERVAL_S
    mean = sum(xs) / len(xs)
    assert 0.049 < mean < 0.055  # stalls add a little
    assert sum(x > 0.09 for x in xs) / len(xs) == pytest.approx(tr.STALL_P, abs=0.005)


@settings(max_examples=60)
@given(st.integers(0, 10_000), st.floats(0, 10), st.sampled_from(["pose", "twist"]))
def test_commands_are_valid_protocol_messages(seed: int, t: float, mode: str) -> None:
    rng = random.Random(seed)
    ep = tr.reach_and_grasp(rng)
    msg = tr.command(ep, t, mode, seq=seed, t_ms=1.7e12, rng=rng)  # type: ignore[arg-type]
    parsed = parse_client_message(msgspec.json.encode(msg))
    assert isinstance(parsed, Cmd) and parsed.mode == mode and parsed.seq == seed
    if mode == "twist":
        assert msg.twist is not None and all(abs(c) <= 0.5 for c in msg.twist.v)


def test_mode_of() -> None:
    assert [tr.mode_of(i, "mixed") for i in range(4)] == ["pose", "twist", "pose", "twist"]
    assert tr.mode_of(3, "pose") == "pose"
    with pytest.raises(ValueError):
        tr.mode_of(0, "joystick")


def test_deterministic_for_a_seed() -> None:
    assert tr.reach_and_grasp(random.Random(9)) == tr.reach_and_grasp(random.Random(9))
    finishes = {tr.reach_and_grasp(random.Random(s)).finish for s in range(200)}
    assert finishes == {"end", "reset"}


def _state(obj: list[float], ee_p: list[float], ee_q: list[float], episode: int = 0) -> dict:
    return {"type": "state", "episode": episode, "ee": {"p": ee_p, "q": ee_q}, "obs": {"object": obj}}


DOWN = [0.0, 1.0, 0.0, 0.0]  # a TCP pointing down (x axis along world x, yaw 0)


def _zquat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def test_aim_is_the_object_from_the_tcp_and_the_shortest_square_turn() -> None:
    a = tr.aim(_state([0.55, -0.05, 0.83, *_zquat(0.3)], [0.45, 0.0, 1.0], DOWN))
    assert a is not None
    assert a.offset == pytest.approx((0.10, -0.05, -0.17))
    assert a.yaw == pytest.approx(0.3)
    # a cube turned 80 degrees is gripped by turning -10: a square's faces repeat every 90
    turned = tr.aim(_state([0.5, 0.0, 0.8, *_zquat(math.radians(80))], [0.5, 0.0, 1.0], DOWN))
    assert turned is not None and turned.yaw == pytest.approx(math.radians(-10))


def test_no_aim_without_an_object_in_the_state() -> None:
    assert tr.aim({"type": "state", "ee": {"p": [0, 0, 1], "q": DOWN}}) is None
    assert tr.aim(_state([], [0.0, 0.0, 1.0], DOWN)) is None


def test_an_aimed_episode_grips_at_the_object_turned_square_to_it() -> None:
    target = tr.Aim((0.10, -0.05, -0.17), 0.3)
    ep = tr.reach_and_grasp(random.Random(4), target=target)
    grip = next(w for w in ep.waypoints if w.closed)  # where the fingers close
    assert grip.p[0] == pytest.approx(0.10, abs=0.012) and grip.p[1] == pytest.approx(-0.05, abs=0.012)
    assert grip.p[2] == pytest.approx(-0.17 + tr.GRASP_ABOVE_CENTRE_M)
    assert ep.waypoints[-1].p[2] > grip.p[2] + 0.1  # lifted
    assert tr.yaw_at(ep, 0.0) == 0.0 and tr.yaw_at(ep, grip.t) == pytest.approx(0.3)
    # the pose command carries the turn: its quaternion's yaw is the target's, give or take the tremor
    cmd = tr.command(ep, grip.t, "pose", seq=1, t_ms=0.0, rng=random.Random(5))
    assert cmd.pose is not None
    w, x, y, z = cmd.pose.q
    assert math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)) == pytest.approx(0.3, abs=0.05)


def test_an_unaimed_episode_reaches_a_random_point_without_turning() -> None:
    ep = tr.reach_and_grasp(random.Random(6))
    assert all(w.yaw == 0.0 for w in ep.waypoints)
    assert max(abs(w.p[0]) for w in ep.waypoints) <= 0.12

"""Scripted reach-and-grasp episodes with human-like timing: what a synthetic operator sends.

Pure: randomness comes in as a `random.Random`, time as an argument, the object's place as a value
read from a state (`aim`). A pose-mode client streams the device pose (relative motion since the
clutch engaged, which the worker maps 1:1 onto the end effector's target); a twist-mode client
streams the velocity of the same path. Send intervals jitter around the control period like a
browser's timer does, with an occasional stall (a tab or a phone hiccup).

An operator aimed at the task's first object goes where a real one goes: over it, down to it, turned
square to it (pose mode), closes, lifts; so the worker does the work real sessions cost (contacts,
the grasp check near and holding the object, episodes that succeed). Without an aim (a task without
objects, or `--reach random`) it reaches to a random point a few cm to ~15 cm away.
"""

from __future__ import annotations

import itertools
import math
import random
from dataclasses import dataclass
from typing import Literal

import numpy as np

from protocol import quat
from protocol.messages import Cmd, Pose, Twist

Mode = Literal["pose", "twist"]
Vec3 = tuple[float, float, float]

MIN_INTERVAL_S = 0.030  # never faster than ~33 Hz: the gateway drops commands past 40/s
STALL_P = 0.01  # chance per send of a stall
STALL_S = (0.1, 0.3)  # stall length range (twist clients hit the 250 ms dead-man on the long ones)


@dataclass(frozen=True)
class Waypoint:
    """Device position (m, relative to the engage point) and gripper at time t (s since start)."""

    t: float
    p: Vec3
    closed: bool
    yaw: float = 0.0  # device rotation about the vertical (rad) since the engage point


@dataclass(frozen=True)
class Episode:
    waypoints: tuple[Waypoint, ...]
    finish: Literal["end", "reset"]  # how the operator closes it

    @property
    def duration(self) -> float:
        return self.waypoints[-1].t


@dataclass(frozen=True)
class Aim:
    """Where the object is from the TCP (m, world axes) and the turn about the vertical (rad) that
    sets the fingers square across it."""

    offset: Vec3
    yaw: float


GRASP_ABOVE_CENTRE_M = 0.015  # the TCP a little above the object's centre, as the scripted experts grip
AIM_NOISE_M = 0.003  # a person lines the fingers up to a few mm


def aim(state: dict) -> Aim | None:
    """The aim at the task's first object from a decoded `state` message (`obs.object`: pos + quat
    wxyz per body; `ee`: the TCP's pose), or None when the state carries no object."""
    obs = state.get("obs") or {}
    obj = obs.get("object") or []
    ee = state.get("ee") or {}
    if len(obj) < 7 or len(ee.get("p", ())) < 3 or len(ee.get("q", ())) < 4:
        return None
    p = ee["p"]
    turn = quat.square_yaw(quat.yaw(np.asarray(obj[3:7])) - quat.yaw(np.asarray(ee["q"])))
    return Aim((obj[0] - p[0], obj[1] - p[1], obj[2] - p[2]), turn)


def reach_and_grasp(
    rng: random.Random, speed: float = 0.15, reset_p: float = 0.1, target: Aim | None = None
) -> Episode:
    """Approach a point above the object, descend, close, lift, hold; ~4-8 s like a quick operator.

    With a `target`, the point is the object (a few mm off, as a person aims) and the device turns
    square to it on the way; without one, a random offset of a few cm to ~15 cm (inside every task's
    workspace from the home pose). Each leg takes distance / speed plus a human reaction pause.
    """
    if target is None:  # the draws of the random reach as they always were: same seed, same motion
        dx, dy = rng.uniform(-0.12, 0.12), rng.uniform(-0.12, 0.12)
        depth, top = rng.uniform(0.06, 0.12), rng.uniform(0.06, 0.12)
        hover, grip_z, yaw = 0.0, -depth, 0.0
    else:
        dx = target.offset[0] + rng.gauss(0.0, AIM_NOISE_M)
        dy = target.offset[1] + rng.gauss(0.0, AIM_NOISE_M)
        grip_z = target.offset[2] + GRASP_ABOVE_CENTRE_M
        hover, top = grip_z + rng.uniform(0.06, 0.12), grip_z + rng.uniform(0.12, 0.18)
        yaw = target.yaw
    legs: list[tuple[Vec3, bool, float]] = [
        ((dx, dy, hover), False, rng.uniform(0.2, 0.6)),  # reach over the object (and turn square to it)
        ((dx, dy, grip_z), False, rng.uniform(0.1, 0.4)),  # descend
        ((dx, dy, grip_z), True, rng.uniform(0.3, 0.6)),  # close and wait for the grip
        ((dx, dy, top), True, rng.uniform(0.3, 0.8)),  # lift and hold
    ]
    t = rng.uniform(0.2, 0.5)  # reaction time before moving
    here: Vec3 = (0.0, 0.0, 0.0)
    wps = [Waypoint(0.0, here, False), Waypoint(t, here, False)]
    for goal, closed, pause in legs:
        dist = math.dist(here, goal)
        if dist > 0:
            t += dist / speed
            wps.append(Waypoint(t, goal, wps[-1].closed, yaw))
        if closed != wps[-1].closed:
            wps.append(Waypoint(t, goal, closed, yaw))
        t += pause
        wps.append(Waypoint(t, goal, closed, yaw))
        here = goal
    return Episode(tuple(wps), "reset" if rng.random() < reset_p else "end")


def _smooth(u: float) -> float:
    """Minimum-jerk-like ease in/out: zero velocity at both ends of a leg, like a hand."""
    return u * u * (3.0 - 2.0 * u)


def _smooth_d(u: float) -> float:
    return 6.0 * u * (1.0 - u)


def _leg(ep: Episode, t: float) -> tuple[Waypoint, Waypoint]:
    wps = ep.waypoints
    if t <= wps[0].t:
        return wps[0], wps[0]
    for a, b in itertools.pairwise(wps):
        if a.t <= t < b.t:
            return a, b
    return wps[-1], wps[-1]


def pose_at(ep: Episode, t: float) -> tuple[Vec3, bool]:
    """Device position and gripper at time t (clamped to the episode)."""
    a, b = _leg(ep, t)
    if b.t <= a.t:
        return a.p, a.closed
    s = _smooth((t - a.t) / (b.t - a.t))
    return (
        a.p[0] + (b.p[0] - a.p[0]) * s,
        a.p[1] + (b.p[1] - a.p[1]) * s,
        a.p[2] + (b.p[2] - a.p[2]) * s,
    ), a.closed


def yaw_at(ep: Episode, t: float) -> float:
    """Device rotation about the vertical at time t (rad), eased like the position."""
    a, b = _leg(ep, t)
    if b.t <= a.t:
        return a.yaw
    return a.yaw + (b.yaw - a.yaw) * _smooth((t - a.t) / (b.t - a.t))


def velocity_at(ep: Episode, t: float) -> Vec3:
    """Exact derivative of `pose_at` (m/s): what a twist-mode operator commands."""
    a, b = _leg(ep, t)
    if b.t <= a.t:
        return (0.0, 0.0, 0.0)
    k = _smooth_d((t - a.t) / (b.t - a.t)) / (b.t - a.t)
    return ((b.p[0] - a.p[0]) * k, (b.p[1] - a.p[1]) * k, (b.p[2] - a.p[2]) * k)


def next_interval(rng: random.Random, rate_hz: float, jitter: float = 0.15) -> float:
    """Seconds until the next send: Gaussian around 1/rate (σ = jitter·period), rare stalls, floored."""
    period = 1.0 / rate_hz
    if rng.random() < STALL_P:
        return rng.uniform(*STALL_S)
    return max(MIN_INTERVAL_S, rng.gauss(period, jitter * period))


def _noisy_quat(rng: random.Random, sigma_rad: float) -> list[float]:
    """A unit quaternion (w, x, y, z) a small random rotation away from identity (hand tremor)."""
    ax = [rng.gauss(0.0, 1.0) for _ in range(3)]
    norm = math.sqrt(sum(c * c for c in ax)) or 1.0
    angle = rng.gauss(0.0, sigma_rad)
    s = math.sin(angle / 2.0) / norm
    return [math.cos(angle / 2.0), ax[0] * s, ax[1] * s, ax[2] * s]


def command(
    ep: Episode,
    t: float,
    mode: Mode,
    seq: int,
    t_ms: float,
    rng: random.Random,
    pos_noise_m: float = 0.001,
    rot_noise_rad: float = 0.01,
    max_speed: float = 0.5,
) -> Cmd:
    """The `cmd` message for time t of the episode: noisy pose (engaged) or clipped noisy twist."""
    if mode == "pose":
        p, _ = pose_at(ep, t)
        noisy = [round(c + rng.gauss(0.0, pos_noise_m), 5) for c in p]
        turned = quat.turn_z(yaw_at(ep, t), np.array(_noisy_quat(rng, rot_noise_rad)))
        q = [round(float(c), 6) for c in turned]
        return Cmd(seq=seq, t=t_ms, mode="pose", pose=Pose(p=noisy, q=q), engaged=True)
    v = [c + rng.gauss(0.0, pos_noise_m * 20.0) for c in velocity_at(ep, t)]
    v = [round(max(-max_speed, min(max_speed, c)), 5) for c in v]
    w = [round(rng.gauss(0.0, rot_noise_rad * 5.0), 5) for _ in range(3)]
    return Cmd(seq=seq, t=t_ms, mode="twist", twist=Twist(v=v, w=w))


def mode_of(index: int, mode: str) -> Mode:
    """Client `index`'s control mode: as asked, or alternating pose/twist for `mixed`."""
    if mode == "mixed":
        return "pose" if index % 2 == 0 else "twist"
    if mode not in ("pose", "twist"):
        raise ValueError(f"unknown mode {mode!r}: pose, twist or mixed")
    return mode  # type: ignore[return-value]

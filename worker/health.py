"""The worker's health verdicts (pure): is it ready (registered and ticking) and live (its loop moves)?

Kubernetes asks two questions with different consequences. Readiness ("should it count as up?")
gates rollouts (`maxUnavailable: 0` waits for the new worker to be ready before an old one goes) and
may depend on Redis: a worker cut off from the bus serves nobody. Liveness ("should it be restarted?")
must not: a Redis outage makes every worker unready, and restarting them all would only lose their
journals' open episodes. So liveness asks one thing, whether the tick loop still goes round (a
failed, backed-off tick counts: the loop is alive and retrying), which is exactly what a hung
renderer, a deadlocked encoder or a stuck engine step stops.

The tick loop writes monotonic times into `HealthState`; the probe server (worker/health_server.py)
passes the clock to `ready` or `live` and serves what it returns. No clock, socket or Redis in here.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class HealthLimits:
    """How stale each signal may be. The loop goes round at least every backoff cap (2 s) even while
    Redis is down, and a successful tick comes every task period (50 ms at 20 Hz), so both limits are
    generous multiples: a busy, shared node must not look dead."""

    ready_stale_s: float = 5.0  # no successful tick for this long: not ready
    live_stale_s: float = 30.0  # the loop has not gone round for this long: not live (restart)


@dataclass
class HealthState:
    """What the tick loop last did, in monotonic seconds (None: not yet). Written by the tick thread
    (plain attribute stores), read by the probe thread."""

    loop_at: float | None = None  # the loop last went round (a tick, failed or not)
    tick_at: float | None = None  # the last tick that reached Redis and back
    registered: bool = False  # the registry holds this worker (False again once reaped, until re-registered)
    draining: bool = False
    stopped: bool = False  # the loop has ended (drained or stopped): shutting down


@dataclass(frozen=True)
class Verdict:
    ok: bool
    reason: str  # said in the probe's body: what a `kubectl describe pod` reader needs to know


def ready(state: HealthState, now: float, limits: HealthLimits = HealthLimits()) -> Verdict:
    """Ready: registered, and a tick reached Redis within `ready_stale_s`. Draining stays ready (it is
    still serving its sessions; an unready draining pod would only make a rollout surge another)."""
    if state.stopped:
        return Verdict(False, "stopped: the tick loop has ended")
    if not state.registered:
        return Verdict(False, "not registered in the worker registry")
    if state.tick_at is None:
        return Verdict(False, "registered, no tick yet")
    age = now - state.tick_at
    if age > limits.ready_stale_s:
        return Verdict(False, f"no successful tick for {age:.1f} s (Redis unreachable?)")
    suffix = " (draining)" if state.draining else ""
    return Verdict(True, f"registered and ticking, last tick {age:.2f} s ago{suffix}")


def live(state: HealthState, now: float, limits: HealthLimits = HealthLimits()) -> Verdict:
    """Live: the tick loop went round within `live_stale_s`, whatever Redis does. Before the loop
    starts (model compile, GL context, first registration) it is not live: the pod's startup probe
    gives that phase its own, longer, allowance. A loop that has ended is shutting down, not hung."""
    if state.stopped:
        return Verdict(True, "stopped: shutting down")
    if state.loop_at is None:
        return Verdict(False, "starting: the tick loop has not run yet")
    age = now - state.loop_at
    if age > limits.live_stale_s:
        return Verdict(False, f"the tick loop has not advanced for {age:.1f} s (hung tick?)")
    return Verdict(True, f"the tick loop advanced {age:.2f} s ago")

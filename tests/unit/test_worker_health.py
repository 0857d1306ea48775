"""The worker's probe verdicts (worker.health): ready needs the registry and a recent tick; live needs
only the loop going round, so a Redis outage makes a worker unready but never restarts it."""

from __future__ import annotations

from worker.health import HealthLimits, HealthState, live, ready

LIMITS = HealthLimits(ready_stale_s=5.0, live_stale_s=30.0)


def _ticking(now: float = 100.0) -> HealthState:
    return HealthState(loop_at=now, tick_at=now, registered=True)


def test_a_starting_worker_is_neither_ready_nor_live() -> None:
    state = HealthState()
    assert not ready(state, 0.0, LIMITS).ok
    verdict = live(state, 0.0, LIMITS)
    assert not verdict.ok and "starting" in verdict.reason  # the startup probe covers this phase


def test_registered_and_ticking_is_ready_and_live() -> None:
    state = _ticking()
    assert ready(state, 101.0, LIMITS).ok
    assert live(state, 101.0, LIMITS).ok


def test_registered_without_a_tick_is_not_ready() -> None:
    state = HealthState(loop_at=100.0, registered=True)
    assert not ready(state, 100.0, LIMITS).ok
    assert live(state, 100.0, LIMITS).ok


def test_unregistered_is_not_ready_even_while_ticking() -> None:
    state = _ticking()
    state.registered = False  # reaped: the worker re-registers on its next heartbeat
    verdict = ready(state, 100.0, LIMITS)
    assert not verdict.ok and "not registered" in verdict.reason


def test_redis_outage_makes_unready_but_stays_live() -> None:
    state = _ticking(100.0)
    state.loop_at = 120.0  # the loop keeps retrying (backoff), no tick reaches Redis
    verdict = ready(state, 120.0, LIMITS)
    assert not verdict.ok and "no successful tick for 20.0 s" in verdict.reason
    assert live(state, 120.0, LIMITS).ok


def test_ready_limit_is_inclusive_and_then_stale() -> None:
    state = _ticking(100.0)
    assert ready(state, 105.0, LIMITS).ok
    assert not ready(state, 105.01, LIMITS).ok


def test_hung_loop_is_not_live_after_its_limit() -> None:
    state = _ticking(100.0)
    assert live(state, 130.0, LIMITS).ok
    verdict = live(state, 130.5, LIMITS)
    assert not verdict.ok and "has not advanced for 30.5 s" in verdict.reason
    assert not ready(state, 130.5, LIMITS).ok


def test_draining_stays_ready_and_says_so() -> None:
    state = _ticking()
    state.draining = True
    verdict = ready(state, 100.5, LIMITS)
    assert verdict.ok and "draining" in verdict.reason


def test_stopped_worker_is_unready_but_not_restarted() -> None:
    state = _ticking(100.0)
    state.stopped = True  # drained: flushing journals on the way out
    assert not ready(state, 500.0, LIMITS).ok
    assert live(state, 500.0, LIMITS).ok


def test_default_limits_outlast_the_loop_backoff_cap() -> None:
    limits = HealthLimits()
    assert limits.live_stale_s > 2.0 * 5  # the loop waits at most 2 s (Backoff cap) between tries
    assert limits.ready_stale_s > 1.0  # several heartbeats' worth

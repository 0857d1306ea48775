"""The scaling policy, exhaustively: pure functions, time passed in."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cobalt_operator.local import plan
from cobalt_operator.policy import (
    COST_PER_SESSION,
    DRAINING_COST,
    IDLE_COST,
    REASONS,
    Decision,
    PoolSpec,
    ScalingPolicy,
    deletion_cost,
    desired_workers,
)
from protocol.registry import WorkerStatus


def w(name: str, used: int = 0, slots: int = 4, alive: bool = True, draining: bool = False) -> WorkerStatus:
    return WorkerStatus(name, slots, used, alive, draining)


@pytest.mark.parametrize(
    ("used", "queued", "buffer", "slots", "lo", "hi", "want"),
    [
        (0, 0, 0, 4, 0, 10, 0),
        (0, 0, 0, 4, 1, 10, 1),  # min
        (1, 0, 0, 4, 0, 10, 1),
        (4, 0, 0, 4, 0, 10, 1),  # exactly full
        (4, 1, 0, 4, 0, 10, 2),  # one queued: one more worker
        (3, 0, 2, 4, 0, 10, 2),  # the buffer counts as demand
        (100, 100, 0, 4, 0, 10, 10),  # max
        (0, 0, 8, 4, 0, 10, 2),
        (7, 0, 0, 1, 2, 5, 5),
    ],
)
def test_desired_workers(
    used: int, queued: int, buffer: int, slots: int, lo: int, hi: int, want: int
) -> None:
    assert desired_workers(used, queued, buffer, slots, lo, hi) == want


def test_desired_workers_rejects_nonsense() -> None:
    with pytest.raises(ValueError):
        desired_workers(1, 0, 0, 0, 0, 1)
    with pytest.raises(ValueError):
        desired_workers(1, 0, 0, 4, 3, 2)
    with pytest.raises(ValueError):
        PoolSpec(slots_per_worker=2, min_workers=3, max_workers=2)
    with pytest.raises(ValueError):
        PoolSpec(slots_per_worker=2, buffer=-1)


def test_deletion_cost_orders_drained_idle_busy() -> None:
    assert deletion_cost(0, draining=True) == DRAINING_COST
    assert deletion_cost(0, draining=False) == IDLE_COST
    assert DRAINING_COST < IDLE_COST < deletion_cost(1, False) < deletion_cost(2, False)
    assert deletion_cost(3, draining=True) == 3 * COST_PER_SESSION  # draining but busy: still protected
    assert deletion_cost(10**9, False) == 2**31 - 1  # int32 annotation


def spec(**kw: float) -> PoolSpec:
    base = {"slots_per_worker": 2, "min_workers": 1, "max_workers": 5, "buffer": 0, "scale_down_delay_s": 10}
    base.update(kw)
    return PoolSpec(**base)  # type: ignore[arg-type]


def test_scale_up_is_immediate() -> None:
    p = ScalingPolicy(spec())
    d = p.decide(0, current=1, queued=3, workers=[w("a", used=2, slots=2)])
    assert (d.replicas, d.reason, d.drain) == (3, "scale-up", ())
    assert d.changes(1)


def test_at_max_and_at_min_and_steady() -> None:
    p = ScalingPolicy(spec(max_workers=3))
    assert p.decide(0, 3, 50, [w("a", 2, 2)]).reason == "at-max"
    assert p.decide(0, 1, 0, []).reason == "at-min"
    assert p.decide(0, 2, 0, [w("a", 2, 2), w("b", 1, 2)]).reason == "steady"
    assert set(REASONS) >= {"at-max", "at-min", "steady", "scale-up", "scale-down", "hold-delay", "hold-busy"}


def test_scale_down_waits_for_the_delay_and_resets_when_demand_returns() -> None:
    p = ScalingPolicy(spec(scale_down_delay_s=10))
    workers = [w("a", 1, 2), w("b"), w("c")]
    assert p.decide(0, 3, 0, workers).reason == "hold-delay"
    assert p.decide(9.9, 3, 0, workers).reason == "hold-delay"
    # demand returns to the current size: the clock restarts
    full = [w("a", 2, 2), w("b", 2, 2), w("c", 2, 2)]
    assert p.decide(10, 3, 0, full).reason == "steady"
    assert p.decide(11, 3, 0, workers).reason == "hold-delay"
    assert p.decide(20.9, 3, 0, workers).reason == "hold-delay"
    d = p.decide(21, 3, 0, workers)
    assert (d.reason, d.replicas, set(d.drain)) == ("scale-down", 1, {"b", "c"})


def test_scale_down_never_picks_a_busy_worker_nor_goes_below_busy() -> None:
    p = ScalingPolicy(spec(scale_down_delay_s=0, min_workers=0))
    workers = [w("a", 1, 4), w("b", 1, 4), w("c", 0, 4), w("d", 0, 4)]
    d = p.decide(0, 4, 0, workers)  # demand 2 -> 1 worker, but two are busy
    assert (d.replicas, set(d.drain), d.busy) == (2, {"c", "d"}, 2)


def test_hold_busy_then_scale_down_as_soon_as_a_session_leaves() -> None:
    p = ScalingPolicy(spec(scale_down_delay_s=5, min_workers=0))
    busy = [w("a", 1, 4), w("b", 1, 4)]
    assert p.decide(0, 2, 0, busy).reason == "hold-delay"
    assert p.decide(6, 2, 0, busy).reason == "hold-busy"
    d = p.decide(7, 2, 0, [w("a", 1, 4), w("b", 0, 4)])
    assert (d.reason, d.replicas, d.drain) == ("scale-down", 1, ("b",))


def test_vacant_replicas_go_before_draining_anyone() -> None:
    # 4 replicas, 2 workers registered (2 pods pending); demand ceil((1 + 2) / 2) = 2.
    d = ScalingPolicy(spec(scale_down_delay_s=0, buffer=2)).decide(0, 4, 0, [w("a", 1, 2), w("b")])
    assert (d.reason, d.replicas, d.drain) == ("scale-down", 2, ())  # the pending ones suffice
    d = ScalingPolicy(spec(scale_down_delay_s=0)).decide(0, 4, 0, [w("a", 1, 2), w("b")])
    assert (d.replicas, d.drain) == (1, ("b",))  # demand 1: the idle b goes too, busy a stays


def test_already_draining_and_dead_workers_are_not_counted_again() -> None:
    p = ScalingPolicy(spec(scale_down_delay_s=0, min_workers=0))
    workers = [w("a", 1, 2), w("b", draining=True), w("c", alive=False), w("d")]
    d = p.decide(0, 2, 0, workers)
    assert d.drain == ("d",) and d.replicas == 1


def test_after_a_scale_down_the_next_step_waits_a_full_delay() -> None:
    p = ScalingPolicy(spec(scale_down_delay_s=5, min_workers=0, buffer=0))
    assert p.decide(0, 3, 0, [w("a", 1, 2), w("b"), w("c")]).reason == "hold-delay"
    assert p.decide(5, 3, 0, [w("a", 1, 2), w("b"), w("c")]).reason == "scale-down"
    assert p.decide(6, 1, 0, [w("a", 0, 2)]).reason == "hold-delay"
    assert p.decide(11, 1, 0, [w("a", 0, 2)]).replicas == 0


def test_local_plan_maps_drained_workers_to_their_processes() -> None:
    d = Decision(replicas=1, desired=1, reason="scale-down", drain=("w2",))
    assert plan(d, [10, 20], {"w1": 10, "w2": 20}).stop == (20,)
    up = Decision(replicas=3, desired=3, reason="scale-up")
    assert (plan(up, [10], {"w1": 10}).start, plan(up, [10], {}).stop) == (2, ())
    # a vacant removal stops a process that has not registered yet, never a registered one
    vac = Decision(replicas=1, desired=1, reason="scale-down")
    assert plan(vac, [10, 30], {"w1": 10}).stop == (30,)


workers_st = st.lists(
    st.builds(lambda used, slots, alive, draining: (min(used, slots), slots, alive, draining),
              st.integers(0, 8), st.integers(1, 8), st.booleans(), st.booleans()),
    max_size=12,
)


@settings(max_examples=300, deadline=None)
@given(
    raw=workers_st,
    current=st.integers(0, 15),
    queued=st.integers(0, 40),
    slots=st.integers(1, 8),
    lo=st.integers(0, 4),
    span=st.integers(0, 10),
    buffer=st.integers(0, 10),
    times=st.lists(st.floats(0, 100), min_size=1, max_size=6),
)
def test_properties(raw: list[tuple[int, int, bool, bool]], current: int, queued: int, slots: int,
                    lo: int, span: int, buffer: int, times: list[float]) -> None:
    workers = [WorkerStatus(f"w{i}", s, u, a, d) for i, (u, s, a, d) in enumerate(raw)]
    ps = PoolSpec(slots, lo, lo + span, buffer, scale_down_delay_s=10)
    p = ScalingPolicy(ps)
    alive = [x for x in workers if x.alive]
    busy = sum(1 for x in alive if x.used > 0)
    used = sum(x.used for x in alive)
    need = math.ceil((used + queued + buffer) / slots)
    for now in sorted(times):
        d = p.decide(now, current, queued, workers)
        assert d.reason in REASONS
        assert d.desired == max(lo, min(lo + span, need))
        if d.replicas > current:  # only ever up to the clamped demand, at once
            assert d.replicas == d.desired and d.reason == "scale-up" and not d.drain
        if d.replicas < current:  # down: never below the demand or the busy workers
            assert d.replicas >= max(d.desired, busy) and d.reason == "scale-down"
        assert d.replicas <= max(current, lo + span)  # above max only if it already was
        drained = {x.worker: x for x in workers if x.worker in d.drain}
        assert len(drained) == len(d.drain)
        assert all(x.alive and x.used == 0 and not x.draining for x in drained.values())
        assert current - d.replicas >= len(d.drain) or d.reason != "scale-down"
        if d.reason == "hold-delay":
            assert d.replicas == current


@settings(max_examples=200, deadline=None)
@given(delay=st.floats(0.5, 100), dt=st.floats(0, 100))
def test_no_scale_down_before_the_delay(delay: float, dt: float) -> None:
    p = ScalingPolicy(PoolSpec(2, 0, 10, 0, delay))
    idle = [w("a"), w("b"), w("c")]
    p.decide(0, 3, 0, idle)
    d = p.decide(dt, 3, 0, idle)
    assert (d.reason == "scale-down") == (dt >= delay)


def test_after_drain_keeps_refused_workers_and_lowers_replicas_only_by_the_drained() -> None:
    d = Decision(replicas=2, desired=1, reason="scale-down", drain=("w2", "w1"), busy=1)
    assert d.after_drain(4, ("w2", "w1")) is d
    one = d.after_drain(4, ("w1",))
    assert (one.replicas, one.drain, one.reason, one.busy) == (3, ("w1",), "scale-down", 2)
    none = d.after_drain(4, ())
    assert (none.replicas, none.drain, none.reason) == (4, (), "hold-busy")
    # Vacant replicas (no worker) still go even when every drain is refused.
    vacant = Decision(replicas=1, desired=1, reason="scale-down", drain=("w1",)).after_drain(3, ())
    assert (vacant.replicas, vacant.reason) == (2, "scale-down")

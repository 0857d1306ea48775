"""The registry's pure core: which reads and scripts each operation runs, and what replies mean.
No Redis here (tests/integration/test_registry.py runs the scripts on a real server)."""

from __future__ import annotations

from typing import Any

import pytest

from protocol.keys import PoolKeys
from protocol.registry import (
    ROSTER_RETRIES,
    Holder,
    RegistryBusy,
    Roster,
    Script,
    Steps,
    claim_steps,
    drain_if_idle_steps,
    release_steps,
    roster_keys,
    status_steps,
)

POOL = PoolKeys("lift", "eu")


def drive(steps: Steps[Any], replies: list[Any]) -> tuple[list[Any], Any]:
    """Feed replies in order; return the ops asked for and the result."""
    ops: list[Any] = []
    try:
        ops.append(next(steps))
        for reply in replies:
            ops.append(steps.send(reply))
    except StopIteration as stop:
        return ops, stop.value
    raise AssertionError(f"steps wanted more than {len(replies)} replies: {ops[-1]}")


def test_claim_reads_the_roster_and_passes_every_workers_keys() -> None:
    ops, claim = drive(
        claim_steps(POOL, "s", user="u", device="d", placement="packed", front=False),
        [[b"w2", b"w1"], [b"assigned", b"w1", 3, [b"gone"]]],
    )
    assert ops[0] == Roster(POOL.capacity)
    script = ops[1]
    assert isinstance(script, Script) and script.name == "claim"
    assert script.keys[:6] == [
        POOL.capacity,
        POOL.used,
        POOL.draining,
        POOL.queue,
        POOL.sessions,
        POOL.ticket,
    ]
    assert script.keys[6:] == roster_keys(POOL, ["w1", "w2"])  # sorted roster, four keys each
    assert script.keys[6:10] == [POOL.alive("w1"), POOL.free("w1"), POOL.worker("w1"), POOL.control("w1")]
    assert script.args[-3:] == [2, "w1", "w2"]
    assert (claim.status, claim.worker, claim.slot, claim.lost) == ("assigned", "w1", 3, ("gone",))


def test_a_stale_roster_is_read_again_and_endless_churn_is_a_typed_error() -> None:
    ops, status = drive(status_steps(POOL), [[b"w1"], [b"stale"], [b"w1", b"w2"], [b"ok", 4, []]])
    assert [type(o) for o in ops] == [Roster, Script, Roster, Script]
    assert ops[3].keys[4:] == roster_keys(POOL, ["w1", "w2"])
    assert status.queued == 4
    steps = status_steps(POOL)
    next(steps)
    with pytest.raises(RegistryBusy):
        for _ in range(ROSTER_RETRIES):
            steps.send([b"w1"])
            steps.send([b"stale"])


def test_release_passes_the_holders_keys_and_retries_if_the_session_moved() -> None:
    ops, freed = drive(release_steps(POOL, "s"), [b"w1:0", [b"stale"], b"w2:1", [b"w2", 1]])
    assert ops[0] == Holder(POOL.sessions, "s")
    assert ops[1].keys[-2:] == [POOL.free("w1"), POOL.control("w1")] and ops[1].args[-1] == "w1"
    assert ops[3].keys[-2:] == [POOL.free("w2"), POOL.control("w2")] and ops[3].args[-1] == "w2"
    assert freed == ("w2", 1)
    ops, freed = drive(release_steps(POOL, "q"), [None, []])  # queued only: no worker keys
    assert len(ops[1].keys) == 4 and ops[1].args[-1] == "" and freed is None


def test_drain_if_idle_runs_nothing_for_nobody_and_returns_what_redis_drained() -> None:
    assert drive(drain_if_idle_steps(POOL, []), []) == ([], ())
    ops, drained = drive(drain_if_idle_steps(POOL, ["w1", "w2"]), [[b"w2"]])
    assert ops == [Script("drain_if_idle", [POOL.capacity, POOL.used, POOL.draining], ["w1", "w2"])]
    assert drained == ("w2",)

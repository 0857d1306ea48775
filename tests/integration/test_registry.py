"""The slot registry's Lua scripts against a real Redis: atomic claims, queueing, reaping."""

from __future__ import annotations

import threading
import time

import redis

from protocol.keys import PoolKeys
from protocol.registry import Registry

POOL = PoolKeys("lift", "local")


def make(url: str) -> tuple[redis.Redis, Registry]:
    client = redis.Redis.from_url(url)
    return client, Registry(client)


def test_claim_assigns_then_queues_fifo_and_release_promotes(redis_url: str) -> None:
    _, reg = make(redis_url)
    reg.register(POOL, "w1", 2, 5000, {"host": "h"})
    a = reg.claim(POOL, "a")
    b = reg.claim(POOL, "b")
    c = reg.claim(POOL, "c")
    d = reg.claim(POOL, "d")
    assert (a.status, b.status) == ("assigned", "assigned")
    assert {a.slot, b.slot} == {0, 1}
    assert (c.status, c.position, d.position, d.length) == ("queued", 1, 2, 2)
    assert reg.release(POOL, "a") == ("w1", a.slot)
    # d is behind c: it cannot jump the queue, c gets the slot.
    assert reg.claim(POOL, "d").status == "queued"
    c2 = reg.claim(POOL, "c")
    assert (c2.status, c2.slot) == ("assigned", a.slot)
    assert reg.claim(POOL, "d").position == 1


def test_claim_is_idempotent_and_release_of_unknown_is_none(redis_url: str) -> None:
    _, reg = make(redis_url)
    reg.register(POOL, "w1", 4, 5000, {})
    first = reg.claim(POOL, "s")
    assert reg.claim(POOL, "s") == first
    assert reg.release(POOL, "nobody") is None


def test_packed_fills_fullest_worker_distributed_spreads(redis_url: str) -> None:
    _, reg = make(redis_url)
    reg.register(POOL, "w1", 4, 5000, {})
    reg.register(POOL, "w2", 4, 5000, {})
    packed = [reg.claim(POOL, f"p{i}").worker for i in range(4)]
    assert len(set(packed)) == 1
    for i in range(4):
        reg.release(POOL, f"p{i}")
    spread = [reg.claim(POOL, f"d{i}", placement="distributed").worker for i in range(4)]
    assert sorted(spread) == ["w1", "w1", "w2", "w2"]


def test_draining_worker_gets_no_new_sessions(redis_url: str) -> None:
    client, reg = make(redis_url)
    reg.register(POOL, "w1", 4, 5000, {})
    reg.register(POOL, "w2", 4, 5000, {})
    client.sadd(POOL.draining, "w1")
    assert {reg.claim(POOL, f"s{i}").worker for i in range(4)} == {"w2"}
    assert reg.claim(POOL, "s5").status == "queued"
    assert reg.heartbeat(POOL, "w1", 5000) == (True, True)


def test_dead_worker_loses_slots_and_reports_its_sessions(redis_url: str) -> None:
    _, reg = make(redis_url)
    reg.register(POOL, "w1", 2, 200, {})
    reg.register(POOL, "w2", 2, 60_000, {})
    held = [reg.claim(POOL, f"s{i}", placement="distributed") for i in range(2)]
    on_w1 = [f"s{i}" for i, c in enumerate(held) if c.worker == "w1"]
    time.sleep(0.3)
    status = reg.status(POOL)
    assert [w.alive for w in status.workers] == [False, True]
    assert sorted(reg.reap(POOL)) == on_w1
    assert [w.worker for w in reg.status(POOL).workers] == ["w2"]
    assert reg.heartbeat(POOL, "w1", 5000) == (False, False)  # a reaped worker must re-register


def test_64_concurrent_claims_for_16_slots_never_double_assign(redis_url: str) -> None:
    _, reg = make(redis_url)
    reg.register(POOL, "w1", 8, 60_000, {})
    reg.register(POOL, "w2", 8, 60_000, {})
    results: dict[str, object] = {}

    def claim(i: int) -> None:
        _, r = make(redis_url)
        results[f"s{i}"] = r.claim(POOL, f"s{i}")

    threads = [threading.Thread(target=claim, args=(i,)) for i in range(64)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assigned = [(c.worker, c.slot) for c in results.values() if c.status == "assigned"]  # type: ignore[attr-defined]
    assert len(assigned) == 16
    assert len(set(assigned)) == 16
    status = reg.status(POOL)
    assert (status.used, status.free, status.queued) == (16, 0, 48)

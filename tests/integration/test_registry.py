"""The slot registry's Lua scripts against a real Redis: atomic claims, queueing, reaping."""

from __future__ import annotations

import shlex
import threading
import time
from typing import Any

import redis

from protocol.keys import PoolKeys
from protocol.registry import Claim, Registry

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
    results: dict[str, Claim] = {}

    def claim(i: int) -> None:
        _, r = make(redis_url)
        results[f"s{i}"] = r.claim(POOL, f"s{i}")

    threads = [threading.Thread(target=claim, args=(i,)) for i in range(64)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assigned = [(c.worker, c.slot) for c in results.values() if c.status == "assigned"]
    assert len(assigned) == 16
    assert len(set(assigned)) == 16
    status = reg.status(POOL)
    assert (status.used, status.free, status.queued) == (16, 0, 48)


def test_drain_if_idle_refuses_a_worker_that_took_a_session(redis_url: str) -> None:
    """The race of issue 17: the operator reads an idle worker, a claim lands on it, then the
    operator drains. The drain must refuse that worker (it keeps its session and its pod)."""
    _, reg = make(redis_url)
    reg.register(POOL, "w1", 2, 60_000, {})
    reg.register(POOL, "w2", 2, 60_000, {})
    seen = reg.status(POOL)  # the operator's read: both idle
    assert [w.used for w in seen.workers] == [0, 0]
    taken = reg.claim(POOL, "s")  # a session arrives between the read and the drain
    assert reg.drain_if_idle(POOL, ["w1", "w2"]) == tuple(w for w in ("w1", "w2") if w != taken.worker)
    after = {w.worker: w for w in reg.status(POOL).workers}
    assert not after[taken.worker].draining and after[taken.worker].used == 1
    # ... and once drained, a worker gets no claim: the next sessions land beside `s`, then queue.
    assert reg.claim(POOL, "t").worker == taken.worker
    assert reg.claim(POOL, "u").status == "queued"
    assert reg.drain_if_idle(POOL, ["nobody"]) == ()


def test_concurrent_claims_and_drains_never_strand_a_session(redis_url: str) -> None:
    """Gateways claim while the operator drains: every session ends on a worker that is not
    draining, and every drained worker is empty (no session is ever drained away)."""
    _, reg = make(redis_url)
    workers = [f"w{i}" for i in range(8)]
    for w in workers:
        reg.register(POOL, w, 1, 60_000, {})
    claims: dict[str, Claim] = {}
    drained: list[str] = []

    def claimer(k: int) -> None:
        _, r = make(redis_url)
        for i in range(k, 16, 2):
            claims[f"s{i}"] = r.claim(POOL, f"s{i}", placement="distributed")

    def drainer() -> None:
        _, r = make(redis_url)
        for w in workers:
            drained.extend(r.drain_if_idle(POOL, [w]))

    threads = [threading.Thread(target=claimer, args=(k,)) for k in (0, 1)] + [
        threading.Thread(target=drainer)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    status = {w.worker: w for w in reg.status(POOL).workers}
    assigned = [c for c in claims.values() if c.status == "assigned"]
    assert assigned and all(not status[c.worker].draining for c in assigned)
    assert all(status[w].used == 0 for w in drained)
    assert len(assigned) + len(drained) == len(workers)  # each slot went to a session or a drain


def test_every_key_a_script_touches_is_declared_in_keys(redis_url: str) -> None:
    """Redis Cluster needs every key a script touches in KEYS. MONITOR shows each command a script
    runs; COMMAND GETKEYS names its keys; each must be one the registry passed in KEYS."""
    client, reg = make(redis_url)
    declared: set[str] = set()
    for name, script in list(reg._scripts.items()):  # record the KEYS of every call

        def spy(*, keys: list[str], args: list[object], _orig: Any = script) -> Any:
            declared.update(keys)
            return _orig(keys=keys, args=args)

        reg._scripts[name] = spy  # type: ignore[assignment]
    inner: list[str] = []
    started = threading.Event()

    def watch() -> None:
        with redis.Redis.from_url(redis_url).monitor() as m:
            started.set()
            while (cmd := m.next_command())["command"] != "ECHO end-of-test":
                if cmd.get("client_type") == "lua":
                    inner.append(cmd["command"])

    t = threading.Thread(target=watch)
    t.start()
    assert started.wait(5)
    time.sleep(0.1)
    reg.register(POOL, "w1", 2, 60_000, {"pod": "p"})
    reg.register(POOL, "w2", 1, 100, {})
    reg.claim(POOL, "a")
    reg.claim(POOL, "b", placement="distributed")
    reg.claim(POOL, "c")
    reg.claim(POOL, "d")  # queued: the ticket counter
    reg.heartbeat(POOL, "w1", 60_000)
    reg.publish(POOL, "w1", [("a", 0, b"x")], 8)
    reg.drain_if_idle(POOL, ["w1", "w2"])
    time.sleep(0.2)
    reg.reap(POOL)
    reg.status(POOL)
    reg.release(POOL, "a")
    client.echo("end-of-test")
    t.join(10)
    touched: set[str] = set()
    for line in inner:
        argv = shlex.split(line)
        if argv[0].upper() in ("PING",):
            continue
        touched.update(str(k) for k in client.command_getkeys(*argv))
    assert len(inner) > 20 and POOL.ticket in touched and POOL.control("w1") in touched
    assert touched <= declared, touched - declared

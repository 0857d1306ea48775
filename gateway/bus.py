"""The Redis side of the gateway's sessions: claims, releases, the command flush, the state relay and
the housekeeping loop (queue promotion, re-homing, leases, revocations, the catalog).

Decisions stay in the session core: what a claim answer means (`Session.claimed`), a lost worker
(`Session.lost`), a refused join (`Session.join_refused`), a revoked token (`Session.terminate`).
This module moves data between Redis and those calls, and hands their effects back to the gateway.

Commands are coalesced: every message only updates a per-pool dict of latest commands, and one MSET
per pool writes them, at most every `FLUSH_INTERVAL_S` (an awaited Redis call per message saturates a
core at ~380 clients; one MSET per loop turn still made the Redis socket's write(2) and read(2) the
gateway's largest cost under load, see docs/benchmarks.md). A command that finds the last flush
older than the interval goes out at once, so a light load waits for nothing. The flush and each
state relay use a connection of their own, called directly (`gateway.lane`: no per-call Task,
timeout or pool checkout; a Redis Cluster keeps the cluster client). State comes back
through one blocking XREAD per pool over all of its local sessions and is forwarded as the worker
encoded it (UTF-8 JSON bytes, sent as text frames): no decode, no re-encode.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import time
from collections import defaultdict
from itertools import chain
from typing import TYPE_CHECKING, Any

import msgspec
import redis

from gateway import metrics
from gateway.arms import arm_key, arms_of
from gateway.auth import Revocations
from gateway.conn import Conn, pool_keys
from gateway.effects import ClaimSlot, ConsumePairCode, IssuePairCode, JoinArm
from gateway.lane import lane_for
from gateway.session import Phase, served_regions
from protocol.backoff import Backoff
from protocol.bus import connect_async
from protocol.keys import POOLS, REVOKED, REVOKED_USERS, TASKS, PoolKeys, user_sessions
from protocol.messages import ErrorCode, SessionCommand, session_command_encoder
from protocol.pairing import CODE_ALPHABET, CODE_LENGTH, AsyncPairing, PairRecord
from protocol.registry import Claim

if TYPE_CHECKING:
    from gateway.server import Gateway

log = logging.getLogger("cobalt.gateway")
USER_LEASE_MS = 30_000  # a user's session entry outlives a crashed gateway by at most this
# At most one command flush per pool this often, instead of one MSET per event-loop turn (the gateway's
# largest cost under load: docs/benchmarks.md); a command waits at most this long (mean half of it, only
# under load) against a 50 ms control tick.
FLUSH_INTERVAL_S = 0.004


def now_ms() -> float:
    return time.time() * 1000.0


class RedisSessions:
    def __init__(self, gw: Gateway) -> None:
        self.gw = gw
        self.redis, self.registry, self.settings = gw.redis, gw.registry, gw.settings
        self.pairing = AsyncPairing(gw.redis)
        self.pending: dict[PoolKeys, dict[str, bytes]] = defaultdict(dict)
        self.flush_wanted = asyncio.Event()
        self.flush_lock = asyncio.Lock()  # a command key deleted (ClearCommands) is never re-set by a flush
        self.lane = lane_for(gw.redis)  # the command flush's own connection (None on a cluster)
        self.relays: dict[PoolKeys, asyncio.Task[None]] = {}
        self.unreleased: set[tuple[PoolKeys, str, str]] = set()  # releases to retry once Redis is back
        self.queue_pools: set[PoolKeys] = set()  # pools whose queue gauge this gateway keeps fresh
        self._catalog_read = -1.0  # monotonic time of the last catalog read

    # ------------------------------------------------------------ commands
    def store(self, conn: Conn, command: SessionCommand, arm: str = "") -> None:
        key = conn.pool.cmd(conn.session.id, arm)
        self.pending[conn.pool][key] = session_command_encoder.encode(command)
        self.flush_wanted.set()

    async def clear_commands(self, pool: PoolKeys, session: str, arms: tuple[str, ...]) -> None:
        """Delete these arms' latest commands, unflushed ones included (after any flush in flight)."""
        async with self.flush_lock:
            for arm in arms:
                self.pending[pool].pop(pool.cmd(session, arm), None)
            await self.redis.delete(*(pool.cmd(session, arm) for arm in arms))

    async def flusher(self) -> None:
        """One MSET per pool carries every command that arrived since the last one (at most one flush
        per `FLUSH_INTERVAL_S`; the first command after a quiet spell goes at once). On a single server
        the MSETs go over a `Lane` of their own (no per-call Task or timeout: gateway/lane.py); on a
        cluster through the cluster client (one pool's keys share a hash tag: one node per MSET).
        While Redis fails, flushes back off (commands keep coalescing, latest wins) and the outage
        is logged once, and its end."""
        loop = asyncio.get_running_loop()
        last = -FLUSH_INTERVAL_S
        backoff = Backoff()
        lane = self.lane
        watch = asyncio.create_task(lane.watch(), name="flush lane watch") if lane is not None else None
        try:
            while not self.gw.closed:
                await self.flush_wanted.wait()
                wait = last + FLUSH_INTERVAL_S - loop.time()
                if wait > 0:
                    await asyncio.sleep(wait)
                last = loop.time()
                self.flush_wanted.clear()
                failed: Exception | None = None
                async with self.flush_lock:
                    batches, self.pending = self.pending, defaultdict(dict)
                    for batch in batches.values():
                        if batch:
                            try:
                                if lane is not None:
                                    await lane.call("MSET", *chain.from_iterable(batch.items()))
                                else:
                                    await self.redis.mset(batch)
                            except Exception as exc:
                                reraise_if_cancelled(exc)
                                failed = exc
                if failed is None:
                    if backoff.failures:
                        log.info("command flush works again")
                        backoff.reset()
                    continue
                if not backoff.failures:
                    log.warning("command flush failed (retrying with backoff): %s", failed)
                await asyncio.sleep(backoff.next())
        finally:
            if watch is not None:
                watch.cancel()
            if lane is not None:
                await lane.close()

    # ------------------------------------------------------------ claims and releases
    async def claim(self, conn: Conn, effect: ClaimSlot) -> None:
        session, pool = conn.session, pool_keys(effect.task, effect.region)
        user = session.identity.user if session.identity else ""
        if not effect.front and session.identity is not None and not await self._within_user_limit(conn):
            limit = self.settings.max_sessions_per_user
            reason = f"{user} already has {limit} session(s); leave one first"
            await self.gw.apply_all(conn, session.join_refused(ErrorCode.TOO_MANY_SESSIONS, reason))
            return
        # The assignment histogram's wait starts here, a re-home's too: from the loss, not from the
        # session's first join (a long session re-homed in 2 s waited 2 s, not its age).
        conn.joined_at = time.time()
        if not effect.front:
            fields = {"user": user, "device": effect.device, "gateway": self.gw.id, "created": int(now_ms())}
            await self.redis.hset(pool.session(session.id), mapping=fields)
        claim = await self.registry.claim(
            pool,
            session.id,
            user=user,
            device=effect.device,
            placement=self.settings.placement,
            front=effect.front,
        )
        await self.on_claim(conn, claim)

    async def _within_user_limit(self, conn: Conn) -> bool:
        """Count the user's live sessions on every gateway (leases expire if a gateway dies)."""
        assert conn.session.identity is not None
        key, now = user_sessions(conn.session.identity.user), now_ms()
        pipe = self.redis.pipeline(transaction=True)
        pipe.zremrangebyscore(key, "-inf", now)
        pipe.zadd(key, {conn.session.id: now + USER_LEASE_MS})
        pipe.zcard(key)
        pipe.pexpire(key, USER_LEASE_MS)
        count = (await pipe.execute())[2]
        if count <= self.settings.max_sessions_per_user:
            return True
        await self.redis.zrem(key, conn.session.id)
        return False

    async def on_claim(self, conn: Conn, claim: Claim) -> None:
        if conn.pool not in self.queue_pools:
            metrics.prepare_pool(conn.pool.task, conn.pool.region)
            self.queue_pools.add(conn.pool)
        effects = conn.session.claimed(
            claim.status, worker=claim.worker, slot=claim.slot, position=claim.position, length=claim.length
        )
        await self.gw.apply_all(conn, effects)

    def assigned(self, conn: Conn, task: str, region: str) -> None:
        metrics.SESSIONS.labels(task, region).inc()
        metrics.ASSIGN_SECONDS.labels(task, region).observe(max(0.0, time.time() - conn.joined_at))
        self._ensure_relay(conn.pool)

    async def undo_claim(self, conn: Conn) -> None:
        await self.registry.release(conn.pool, conn.session.id)

    async def release(self, conn: Conn, sid: str = "") -> None:
        session, pool = conn.session, conn.pool
        sid = sid or session.id
        for key in self._cmd_keys(pool, sid):
            self.pending[pool].pop(key, None)
        user = session.identity.user if session.identity else ""
        try:
            await self._release_in_redis(pool, sid, user)
        except redis.RedisError:  # never leak the slot: retried by housekeeping
            self.unreleased.add((pool, sid, user))
            raise

    def _cmd_keys(self, pool: PoolKeys, sid: str) -> list[str]:
        """Every arm's command key of a session of this pool's task (one for a single-arm task)."""
        arms = arms_of(self.gw.catalog.get(pool.task, {}))
        return [pool.cmd(sid, arm_key(arms, arm)) for arm in arms]

    async def _release_in_redis(self, pool: PoolKeys, sid: str, user: str) -> None:
        freed = await self.registry.release(pool, sid)
        await self.redis.delete(
            *self._cmd_keys(pool, sid), pool.state(sid), pool.session(sid), pool.members(sid)
        )
        if user:
            await self.redis.zrem(user_sessions(user), sid)
        if freed is not None:
            metrics.SESSIONS.labels(pool.task, pool.region).dec()

    # ------------------------------------------------------------ pairing
    async def issue_pair_code(self, conn: Conn, effect: IssuePairCode) -> None:
        """A fresh random code (the core stays pure: randomness and the clock live here)."""
        session = conn.session
        user = session.identity.user if session.identity else ""
        await self.pairing.add_primary(conn.pool, session.id)
        expires = now_ms() + effect.ttl_s * 1000.0
        record = PairRecord(user, session.id, session.task, session.region, effect.arm, expires)
        while True:
            code = "".join(secrets.choice(CODE_ALPHABET) for _ in range(CODE_LENGTH))
            if await self.pairing.issue(code, record, effect.ttl_s):
                break
        await self.gw.apply_all(conn, session.pair_code_issued(code, effect.arm, effect.ttl_s))

    async def consume_pair_code(self, conn: Conn, effect: ConsumePairCode) -> None:
        user = conn.session.identity.user if conn.session.identity else ""
        status, record = await self.pairing.consume(effect.code, user, effect.session, now_ms())
        await self.gw.apply_all(conn, conn.session.pair_code_consumed(status, record))

    async def join_arm(self, conn: Conn, effect: JoinArm) -> None:
        pool = pool_keys(effect.task, effect.region)
        status, where, last_seq = await self.pairing.join_arm(
            pool, effect.session, effect.arm, conn.session.conn_id, effect.key
        )
        await self.gw.apply_all(conn, conn.session.arm_joined(status, where, last_seq))

    async def members_changed(self, pool: PoolKeys, sid: str) -> None:
        """Tell this gateway's devices of `sid` who drives which arm now (others poll: housekeeping)."""
        local = [
            c for c in self.gw.conns.values() if c.session.id == sid and c.session.phase is Phase.ASSIGNED
        ]
        if not local:
            return
        members = await self.pairing.members(pool, sid)
        for conn in local:
            await self.gw.apply_all(conn, conn.session.members_changed(members))

    async def _poll_members(self) -> None:
        """First devices of shared sessions learn of pairings made through other gateways."""
        for conn in list(self.gw.conns.values()):
            session = conn.session
            if session.member and session.router.bound is None and session.phase is Phase.ASSIGNED:
                members = await self.pairing.members(conn.pool, session.id)
                await self.gw.apply_all(conn, session.members_changed(members))

    def follow(self, conn: Conn) -> None:
        self._ensure_relay(conn.pool)

    # ------------------------------------------------------------ state relay
    def _ensure_relay(self, pool: PoolKeys) -> None:
        task = self.relays.get(pool)
        if task is None or task.done():
            self.relays[pool] = asyncio.create_task(self._relay(pool), name=f"relay {pool.name}")

    async def _relay(self, pool: PoolKeys) -> None:
        """Forward each session's state stream to its client, without re-encoding. On a single server
        the XREADs go over a `Lane` of their own (no per-call Task or timeout: gateway/lane.py, whose
        watch drops a read unanswered past its timeout); on a cluster through the cluster client."""
        last: dict[str, bytes | str] = {}
        client = connect_async(self.settings.redis_url)
        lane = lane_for(client)
        watch = asyncio.create_task(lane.watch(), name=f"relay lane watch {pool.name}") if lane else None
        backoff = Backoff()
        conns = self.gw.conns
        try:
            while not self.gw.closed:
                local = [c for c in conns.values() if c.session.phase is Phase.ASSIGNED and c.pool == pool]
                if not local:
                    await asyncio.sleep(0.05)
                    continue
                sids = {pool.state(c.session.id).encode(): c.session.id for c in local}
                try:
                    if lane is not None:
                        ids = [last.get(sid, "0-0") for sid in sids.values()]
                        raw = await lane.call("XREAD", "COUNT", 32, "BLOCK", 100, "STREAMS", *sids, *ids)
                        reply = _xread_reply(raw)
                    else:
                        streams = {key: last.get(sid, "0-0") for key, sid in sids.items()}
                        got = await client.xread(streams, block=100, count=32)
                        reply = [(key, [(i, f[b"m"]) for i, f in entries]) for key, entries in got]
                    backoff.reset()
                except Exception as exc:
                    reraise_if_cancelled(exc)
                    log.warning("state relay for %s: %s", pool.name, exc)
                    await asyncio.sleep(backoff.next())
                    continue
                by_session: dict[str, list[Conn]] = defaultdict(list)  # paired devices share one stream
                for c in local:
                    by_session[c.session.id].append(c)
                for key, entries in reply:
                    sid = sids[key]
                    last[sid] = entries[-1][0]
                    for conn in by_session.get(sid, ()):
                        if conn.session.phase is not Phase.ASSIGNED or conn.session.id != sid:
                            continue
                        for _, message in entries:
                            conn.push(message, droppable=True)  # the worker's bytes, as they are
                active = {c.session.id for c in local}
                for sid in [s for s in last if s not in active]:
                    del last[sid]
        finally:
            if watch is not None:
                watch.cancel()
            if lane is not None:
                await lane.close()
            await client.aclose()

    # ------------------------------------------------------------ housekeeping
    async def refresh_catalog(self) -> None:
        try:
            raw = await self.redis.hgetall(TASKS)
            pools = await self.redis.smembers(POOLS)
            self.gw.redis_ok = True
        except Exception as exc:  # Redis down: keep serving what we know, report degraded health
            if self.gw.redis_ok:
                log.warning("redis unavailable: %s", exc)
            self.gw.redis_ok = False
            return
        self.gw.catalog = {k.decode(): msgspec.json.decode(v) for k, v in raw.items()}
        self.gw.pools = served_regions(p.decode() for p in pools)
        self._catalog_read = time.monotonic()

    async def refresh_for(self, conn: Conn) -> None:
        """A join missed the catalog: re-read it (at most every 100 ms, however many joins miss)."""
        if time.monotonic() - self._catalog_read > 0.1:
            await self.refresh_catalog()
        await self.gw.apply_all(conn, conn.session.catalog_refreshed())

    async def housekeeping(self) -> None:
        tick = 0
        backoff = Backoff(base=0.25, cap=2.0)
        while not self.gw.closed:
            await asyncio.sleep(0.25)
            tick += 1
            try:
                if tick % 8 == 0 or not self.gw.redis_ok:
                    await self.refresh_catalog()
                if self.unreleased:
                    await self._retry_releases()
                await self._promote_queued(refresh_positions=tick % 4 == 0)
                await self._poll_members()
                if tick % 4 == 0:
                    await self._check_assignments()
                    await self._renew_user_leases()
                if tick % 8 == 4:
                    await self._refresh_revocations()
                backoff.reset()
            except Exception as exc:
                reraise_if_cancelled(exc)
                log.warning("housekeeping: %s", exc)
                self.gw.redis_ok = False
                await asyncio.sleep(backoff.next())

    async def _retry_releases(self) -> None:
        for pool, sid, user in list(self.unreleased):
            await self._release_in_redis(pool, sid, user)
            self.unreleased.discard((pool, sid, user))

    async def _renew_user_leases(self) -> None:
        live = [
            c
            for c in self.gw.conns.values()
            if c.session.phase in (Phase.QUEUED, Phase.ASSIGNED) and c.session.identity is not None
        ]
        if not live:
            return
        pipe = self.redis.pipeline(transaction=False)
        until = now_ms() + USER_LEASE_MS
        for conn in live:
            assert conn.session.identity is not None
            key = user_sessions(conn.session.identity.user)
            pipe.zadd(key, {conn.session.id: until})
            pipe.pexpire(key, USER_LEASE_MS)
        await pipe.execute()

    async def _refresh_revocations(self) -> None:
        """Pick up `cobalt token revoke` from Redis and end the sessions it names."""
        ids, users = await self.redis.smembers(REVOKED), await self.redis.hgetall(REVOKED_USERS)
        verifier = self.gw.verifier
        verifier.revocations = Revocations(
            frozenset(i.decode() for i in ids), {k.decode(): float(v) for k, v in users.items()}
        )
        for conn in list(self.gw.conns.values()):
            ident = conn.session.identity
            if ident is not None and verifier.revocations.revoked(ident, ident.issued_at):
                await self.gw.apply_all(
                    conn, conn.session.terminate(ErrorCode.AUTH_REVOKED, "your token was revoked")
                )

    def _by_pool(self, phase: Phase) -> dict[PoolKeys, list[Conn]]:
        groups: dict[PoolKeys, list[Conn]] = defaultdict(list)
        for conn in self.gw.conns.values():
            if conn.session.phase is phase:
                groups[conn.pool].append(conn)
        return groups

    async def _promote_queued(self, refresh_positions: bool) -> None:
        queued = self._by_pool(Phase.QUEUED)
        if refresh_positions:  # the queue gauge must also fall back once this gateway's waiters are served
            for pool in self.queue_pools - queued.keys():
                metrics.QUEUE.labels(pool.task, pool.region).set((await self.registry.status(pool)).queued)
        for pool, conns in queued.items():
            status = await self.registry.status(pool)
            metrics.QUEUE.labels(pool.task, pool.region).set(status.queued)
            if status.free == 0 and not refresh_positions:
                continue
            for conn in conns:
                # The attach this claim may append carries who drives with what: without them a
                # promoted session (or a join racing this loop) recorded demos with no operator/device.
                session = conn.session
                claim = await self.registry.claim(
                    pool,
                    session.id,
                    user=session.identity.user if session.identity else "",
                    device=session.device,
                    placement=self.settings.placement,
                )
                await self.on_claim(conn, claim)

    async def _check_assignments(self) -> None:
        """Re-home sessions whose worker died (its heartbeat expired and the registry reaped it)."""
        for pool, conns in self._by_pool(Phase.ASSIGNED).items():
            await self.registry.reap(pool)
            held = await self.redis.hmget(pool.sessions, [c.session.id for c in conns])
            for conn, where in zip(conns, held, strict=True):
                if where is None and conn.session.phase is Phase.ASSIGNED:
                    log.info("session %s lost its worker %s; re-homing", conn.session.id, conn.session.worker)
                    if conn.session.router.bound is None:  # a paired device holds no slot of its own
                        metrics.SESSIONS.labels(pool.task, pool.region).dec()
                        metrics.REHOMED.labels(pool.task, pool.region).inc()
                    await self.gw.apply_all(conn, conn.session.lost("worker_lost"))


def _xread_reply(raw: Any) -> list[tuple[bytes, list[tuple[bytes, bytes]]]]:
    """A raw XREAD reply (RESP2 list or RESP3 map, None on timeout) as (stream key, [(entry id, the
    "m" field)]): the state streams carry that one field (protocol/registry.py)."""
    if not raw:
        return []
    streams = raw.items() if isinstance(raw, dict) else raw
    return [(key, [(eid, _field_m(fields)) for eid, fields in entries]) for key, entries in streams]


def _field_m(fields: list[bytes]) -> bytes:
    if fields[0] == b"m":
        return fields[1]
    return dict(zip(fields[::2], fields[1::2], strict=True))[b"m"]


def reraise_if_cancelled(exc: BaseException) -> None:
    """redis-py can turn a cancellation in the middle of a command into a connection error; a loop
    that retries on errors must still stop when its task is cancelled."""
    task = asyncio.current_task()
    if task is not None and task.cancelling():
        raise asyncio.CancelledError() from exc

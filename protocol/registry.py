"""The slot registry: atomic Lua scripts over the keys of one pool.

Every change of who holds which slot happens inside one script, so no slot is ever given to two
sessions, however many gateways claim at once. A worker whose heartbeat key has expired is reaped
inside the same scripts before any placement decision: its slots vanish and its sessions are
returned as lost, so they can be re-homed. A worker is drained only while it holds no session
(`drain_if_idle`), and a claim never lands on a draining worker: both are scripts, so a session
claimed while the operator decides is never drained away.

Redis Cluster: every key a script touches is passed in KEYS (the scripts build no key names;
`protocol.keys.PoolKeys` is the only place names are made), and all of a pool's keys share its
`{task:region}` hash tag, so each script runs on the one node that owns the pool. The per-worker
keys (heartbeat, free slots, record, control stream) of a pool are found through its roster (the
capacity hash): the caller reads the roster, passes those keys, and the script refuses with
`stale` if the roster changed in between; the caller then reads it again (optimistic, like WATCH).

The shape is the websockets one: the core (`*_steps` generators) says which reads and scripts to
run and what their replies mean, without I/O; `Registry` (a `redis.Redis` or `RedisCluster`) and
`AsyncRegistry` (their asyncio twins) only carry the steps out.
"""

from __future__ import annotations

from collections.abc import Generator, Sequence
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

import msgspec

from protocol.keys import CONTROL_MAXLEN, PoolKeys

T = TypeVar("T")
Placement = Literal["packed", "distributed"]
ROSTER_RETRIES = 16  # a roster changes only when a worker registers or is reaped


class RegistryBusy(RuntimeError):
    """The pool's roster changed on every one of ROSTER_RETRIES tries (workers churning)."""


# Shared Lua: the roster passed in KEYS/ARGV, checked against the capacity hash, and the reaper.
_ROSTER = """
local function roster(capacity, first, at)
  -- ARGV[at] = n, ARGV[at+1..at+n] = workers; KEYS[first + 4(i-1) ..] = alive, free, record, control
  local n, r = tonumber(ARGV[at]), {}
  for i = 1, n do
    local k = first + 4 * (i - 1)
    r[ARGV[at + i]] = {alive = KEYS[k], free = KEYS[k + 1], record = KEYS[k + 2], control = KEYS[k + 3]}
  end
  if redis.call('HLEN', capacity) ~= n then return nil end
  for w, _ in pairs(r) do
    if redis.call('HEXISTS', capacity, w) == 0 then return nil end
  end
  return r
end
local function split(a) local w, s = string.match(a, '^(.*):(%d+)$'); return w, s end
local function reap(r, capacity, used, draining, sessions)
  local dead, any = {}, false
  for w, k in pairs(r) do
    if redis.call('EXISTS', k.alive) == 0 then
      dead[w] = true; any = true
      redis.call('HDEL', capacity, w); redis.call('ZREM', used, w); redis.call('SREM', draining, w)
      redis.call('DEL', k.free, k.record, k.control)
    end
  end
  local lost = {}
  if any then
    local all = redis.call('HGETALL', sessions)
    for i = 1, #all, 2 do
      local w = split(all[i + 1])
      if dead[w] then redis.call('HDEL', sessions, all[i]); table.insert(lost, all[i]) end
    end
  end
  return lost
end
"""

# KEYS: capacity used draining queue sessions ticket, roster keys | ARGV: session placement user device
# front maxlen, roster
_CLAIM = (
    _ROSTER
    + """
local sid, placement = ARGV[1], ARGV[2]
local r = roster(KEYS[1], 7, 7)
if not r then return {'stale'} end
local lost = reap(r, KEYS[1], KEYS[2], KEYS[3], KEYS[5])
local held = redis.call('HGET', KEYS[5], sid)
if held then local w, s = split(held); return {'assigned', w, tonumber(s), lost} end
local caps = redis.call('HGETALL', KEYS[1])
local best, best_used, free_total = nil, 0, 0
for i = 1, #caps, 2 do
  local w, cap = caps[i], tonumber(caps[i + 1])
  if redis.call('SISMEMBER', KEYS[3], w) == 0 then
    local u = tonumber(redis.call('ZSCORE', KEYS[2], w) or '0')
    if u < cap then
      free_total = free_total + cap - u
      local better
      if best == nil then better = true
      elseif u == best_used then better = w < best
      elseif placement == 'distributed' then better = u < best_used
      else better = u > best_used end
      if better then best, best_used = w, u end
    end
  end
end
local rank = redis.call('ZRANK', KEYS[4], sid)
local waiting = redis.call('ZCARD', KEYS[4])
if (rank == false and waiting >= free_total) or (rank ~= false and rank >= free_total) then
  if rank == false then
    local ticket = redis.call('INCR', KEYS[6])
    if ARGV[5] == '1' then ticket = -ticket end
    redis.call('ZADD', KEYS[4], ticket, sid)
  end
  return {'queued', redis.call('ZRANK', KEYS[4], sid) + 1, redis.call('ZCARD', KEYS[4]), lost}
end
local slot = redis.call('SPOP', r[best].free)
if not slot then return redis.error_reply('registry inconsistent: no free slot on ' .. best) end
redis.call('ZINCRBY', KEYS[2], 1, best)
redis.call('HSET', KEYS[5], sid, best .. ':' .. slot)
redis.call('ZREM', KEYS[4], sid)
redis.call('XADD', r[best].control, 'MAXLEN', '~', ARGV[6], '*',
  'op', 'attach', 'slot', slot, 'session', sid, 'user', ARGV[3], 'device', ARGV[4])
return {'assigned', best, tonumber(slot), lost}
"""
)

# KEYS: capacity used queue sessions [free control of the worker read beforehand]
# ARGV: session maxlen worker-read-beforehand ('' = none)  -> {} | {worker, slot} | {'stale'}
_RELEASE = """
local sid = ARGV[1]
local held = redis.call('HGET', KEYS[4], sid)
local w, s = nil, nil
if held then w, s = string.match(held, '^(.*):(%d+)$') end
if (w or '') ~= ARGV[3] then return {'stale'} end
redis.call('ZREM', KEYS[3], sid)
if not held then return {} end
redis.call('HDEL', KEYS[4], sid)
if redis.call('HEXISTS', KEYS[1], w) == 1 then
  redis.call('SADD', KEYS[5], s)
  redis.call('ZINCRBY', KEYS[2], -1, w)
  redis.call('XADD', KEYS[6], 'MAXLEN', '~', ARGV[2], '*', 'op', 'detach', 'slot', s, 'session', sid)
end
return {w, tonumber(s)}
"""

# KEYS: capacity used draining sessions alive free control record | ARGV: worker slots ttl_ms fields...
_REGISTER = """
local w, n = ARGV[1], tonumber(ARGV[2])
redis.call('SET', KEYS[5], '1', 'PX', ARGV[3])
redis.call('HSET', KEYS[1], w, n)
redis.call('ZADD', KEYS[2], 0, w)
redis.call('SREM', KEYS[3], w)
redis.call('DEL', KEYS[6], KEYS[7], KEYS[8])
for i = 0, n - 1 do redis.call('SADD', KEYS[6], i) end
local all = redis.call('HGETALL', KEYS[4])
for i = 1, #all, 2 do
  if string.match(all[i + 1], '^(.*):%d+$') == w then redis.call('HDEL', KEYS[4], all[i]) end
end
if #ARGV > 3 then redis.call('HSET', KEYS[8], unpack(ARGV, 4)) end
return n
"""

# KEYS: capacity draining alive | ARGV: worker ttl_ms  -> {registered, draining}
_HEARTBEAT = """
if redis.call('HEXISTS', KEYS[1], ARGV[1]) == 0 then return {0, 0} end
redis.call('SET', KEYS[3], '1', 'PX', ARGV[2])
return {1, redis.call('SISMEMBER', KEYS[2], ARGV[1])}
"""

# KEYS: capacity used draining | ARGV: workers...  -> the workers now draining
# A worker is drained only while registered and holding no session; the claim script skips
# draining workers, so between the two scripts no session can land on a drained worker.
_DRAIN_IF_IDLE = """
local out = {}
for _, w in ipairs(ARGV) do
  if redis.call('HEXISTS', KEYS[1], w) == 1 and tonumber(redis.call('ZSCORE', KEYS[2], w) or '0') == 0 then
    redis.call('SADD', KEYS[3], w); table.insert(out, w)
  end
end
return out
"""

# KEYS: capacity draining | ARGV: workers...  -> the workers now draining (busy or not)
# Retiring a worker on a template change: it keeps its live sessions and takes no new ones.
_RETIRE = """
local out = {}
for _, w in ipairs(ARGV) do
  if redis.call('HEXISTS', KEYS[1], w) == 1 then redis.call('SADD', KEYS[2], w); table.insert(out, w) end
end
return out
"""

# KEYS: capacity used draining queue sessions, roster keys | ARGV: roster  -> {'stale'} | {lost sessions}
_REAP_ONLY = (
    _ROSTER
    + """
local r = roster(KEYS[1], 6, 1)
if not r then return {'stale'} end
return {'ok', reap(r, KEYS[1], KEYS[2], KEYS[3], KEYS[5])}
"""
)

# KEYS: capacity used draining queue, roster keys | ARGV: roster
# -> {'stale'} | {'ok', queued, {worker, cap, used, alive, draining}...}
_STATUS = (
    _ROSTER
    + """
local r = roster(KEYS[1], 5, 1)
if not r then return {'stale'} end
local out = {}
local caps = redis.call('HGETALL', KEYS[1])
for i = 1, #caps, 2 do
  local w = caps[i]
  table.insert(out, {w, tonumber(caps[i + 1]), tonumber(redis.call('ZSCORE', KEYS[2], w) or '0'),
    redis.call('EXISTS', r[w].alive), redis.call('SISMEMBER', KEYS[3], w)})
end
return {'ok', redis.call('ZCARD', KEYS[4]), out}
"""
)

# KEYS: sessions, then one state stream per entry | ARGV: maxlen worker msgpack([[session, slot, payload]...])
# One command with one packed argument instead of N XADDs (building N commands, or N×3 arguments, costs
# the worker more than Redis spends), and a fence: a state is appended only while the registry still
# gives that slot to this worker, so a worker that was cut off and reaped never serves a session that
# moved elsewhere. Returns the fenced sessions.
_PUBLISH = """
local owner, fenced = ARGV[2], {}
local entries = cmsgpack.unpack(ARGV[3])
for i, e in ipairs(entries) do
  if redis.call('HGET', KEYS[1], e[1]) == owner .. ':' .. e[2] then
    redis.call('XADD', KEYS[i + 1], 'MAXLEN', '~', ARGV[1], '*', 'm', e[3])
  else
    table.insert(fenced, e[1])
  end
end
return fenced
"""

SCRIPTS = {
    "publish": _PUBLISH,
    "claim": _CLAIM,
    "release": _RELEASE,
    "register": _REGISTER,
    "heartbeat": _HEARTBEAT,
    "drain_if_idle": _DRAIN_IF_IDLE,
    "retire": _RETIRE,
    "reap": _REAP_ONLY,
    "status": _STATUS,
}


_msgpack = msgspec.msgpack.Encoder()


def _s(value: Any) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


@dataclass(frozen=True)
class Claim:
    """Result of a claim: assigned (worker, slot) or queued (position of length)."""

    status: Literal["assigned", "queued"]
    worker: str = ""
    slot: int = -1
    position: int = 0
    length: int = 0
    lost: tuple[str, ...] = ()  # sessions of workers reaped during this call

    @classmethod
    def from_reply(cls, reply: Sequence[Any]) -> Claim:
        lost = tuple(_s(x) for x in reply[3])
        if _s(reply[0]) == "assigned":
            return cls("assigned", worker=_s(reply[1]), slot=int(reply[2]), lost=lost)
        return cls("queued", position=int(reply[1]), length=int(reply[2]), lost=lost)


@dataclass(frozen=True)
class WorkerStatus:
    worker: str
    slots: int
    used: int
    alive: bool
    draining: bool

    @property
    def idle(self) -> bool:
        return self.used == 0


@dataclass(frozen=True)
class PoolStatus:
    queued: int
    workers: tuple[WorkerStatus, ...]

    @property
    def used(self) -> int:
        return sum(w.used for w in self.workers if w.alive)

    @property
    def free(self) -> int:
        return sum(w.slots - w.used for w in self.workers if w.alive and not w.draining)

    @classmethod
    def from_reply(cls, reply: Sequence[Any]) -> PoolStatus:
        workers = tuple(WorkerStatus(_s(w), int(c), int(u), bool(a), bool(d)) for w, c, u, a, d in reply[1])
        return cls(int(reply[0]), tuple(sorted(workers, key=lambda w: w.worker)))


# -- the core: the steps of each operation and the meaning of each reply (no I/O)


@dataclass(frozen=True)
class Script:
    """Run one of SCRIPTS with these KEYS and ARGV; the reply is sent back into the steps."""

    name: str
    keys: list[str]
    args: list[Any]


@dataclass(frozen=True)
class Roster:
    """Read the pool's workers (HKEYS of its capacity hash); a list of str is sent back."""

    key: str


@dataclass(frozen=True)
class Holder:
    """Read who holds a session (HGET of the pool's sessions hash); str or None is sent back."""

    key: str
    session: str


Op = Script | Roster | Holder
Steps = Generator[Op, Any, T]


def _stale(reply: Any) -> bool:
    return isinstance(reply, list | tuple) and len(reply) == 1 and _s(reply[0]) == "stale"


def roster_keys(pool: PoolKeys, workers: Sequence[str]) -> list[str]:
    """The per-worker keys the roster-checked scripts touch, four per worker, in roster order."""
    return [k for w in workers for k in (pool.alive(w), pool.free(w), pool.worker(w), pool.control(w))]


def _with_roster(pool: PoolKeys, name: str, keys: list[str], args: list[Any]) -> Steps[Any]:
    """Read the roster, run the script over it; again while the roster moved in between."""
    for _ in range(ROSTER_RETRIES):
        workers = sorted(_s(w) for w in (yield Roster(pool.capacity)))
        reply = yield Script(name, [*keys, *roster_keys(pool, workers)], [*args, len(workers), *workers])
        if not _stale(reply):
            return reply
    raise RegistryBusy(f"roster of {pool.name} kept changing during {name}")


def claim_steps(
    pool: PoolKeys, session: str, *, user: str, device: str, placement: Placement, front: bool
) -> Steps[Claim]:
    keys = [pool.capacity, pool.used, pool.draining, pool.queue, pool.sessions, pool.ticket]
    args = [session, placement, user, device, int(front), CONTROL_MAXLEN]
    return Claim.from_reply((yield from _with_roster(pool, "claim", keys, args)))


def release_steps(pool: PoolKeys, session: str) -> Steps[tuple[str, int] | None]:
    for _ in range(ROSTER_RETRIES):
        held = yield Holder(pool.sessions, session)
        worker = _s(held).rpartition(":")[0] if held else ""
        keys = [pool.capacity, pool.used, pool.queue, pool.sessions]
        if worker:
            keys += [pool.free(worker), pool.control(worker)]
        reply = yield Script("release", keys, [session, CONTROL_MAXLEN, worker])
        if not _stale(reply):
            return (_s(reply[0]), int(reply[1])) if reply else None
    raise RegistryBusy(f"session {session} kept moving during release")


def register_steps(
    pool: PoolKeys, worker: str, slots: int, ttl_ms: int, record: dict[str, Any]
) -> Steps[int]:
    fields = [str(x) for kv in record.items() for x in kv]
    keys = [
        pool.capacity,
        pool.used,
        pool.draining,
        pool.sessions,
        pool.alive(worker),
        pool.free(worker),
        pool.control(worker),
        pool.worker(worker),
    ]
    return int((yield Script("register", keys, [worker, slots, ttl_ms, *fields])))


def heartbeat_steps(pool: PoolKeys, worker: str, ttl_ms: int) -> Steps[tuple[bool, bool]]:
    reply = yield Script("heartbeat", [pool.capacity, pool.draining, pool.alive(worker)], [worker, ttl_ms])
    return bool(reply[0]), bool(reply[1])


def drain_if_idle_steps(pool: PoolKeys, workers: Sequence[str]) -> Steps[tuple[str, ...]]:
    if not workers:
        return ()
    reply = yield Script("drain_if_idle", [pool.capacity, pool.used, pool.draining], list(workers))
    return tuple(_s(w) for w in reply)


def retire_steps(pool: PoolKeys, workers: Sequence[str]) -> Steps[tuple[str, ...]]:
    if not workers:
        return ()
    reply = yield Script("retire", [pool.capacity, pool.draining], list(workers))
    return tuple(_s(w) for w in reply)


def reap_steps(pool: PoolKeys) -> Steps[list[str]]:
    keys = [pool.capacity, pool.used, pool.draining, pool.queue, pool.sessions]
    reply = yield from _with_roster(pool, "reap", keys, [])
    return [_s(x) for x in reply[1]]


def status_steps(pool: PoolKeys) -> Steps[PoolStatus]:
    keys = [pool.capacity, pool.used, pool.draining, pool.queue]
    reply = yield from _with_roster(pool, "status", keys, [])
    return PoolStatus.from_reply(reply[1:])


def publish_steps(
    pool: PoolKeys, worker: str, entries: Sequence[tuple[str, int, bytes]], maxlen: int
) -> Steps[list[str]]:
    keys = [pool.sessions, *(pool.state(sid) for sid, _, _ in entries)]
    packed = _msgpack.encode([(sid, str(slot), p.decode()) for sid, slot, p in entries])  # str: Redis'
    reply = yield Script("publish", keys, [maxlen, worker, packed])  # cmsgpack has no bin type
    return [_s(x) for x in reply]


# -- the executors: carry the steps out, decide nothing


def _finish(stop: StopIteration) -> Any:
    return stop.value


class Registry:
    """Slot claims, releases, worker registration and heartbeats for any pool (sync client:
    `redis.Redis` or `redis.cluster.RedisCluster`)."""

    def __init__(self, client: Any) -> None:
        self._client = client
        self._scripts = {name: client.register_script(src) for name, src in SCRIPTS.items()}

    def _do(self, op: Op) -> Any:
        if isinstance(op, Script):
            return self._scripts[op.name](keys=op.keys, args=op.args)
        if isinstance(op, Roster):
            return self._client.hkeys(op.key)
        return self._client.hget(op.key, op.session)

    def _run(self, steps: Steps[T]) -> T:
        try:
            op = next(steps)
            while True:
                op = steps.send(self._do(op))
        except StopIteration as stop:
            result: T = _finish(stop)
            return result

    def claim(
        self,
        pool: PoolKeys,
        session: str,
        *,
        user: str = "",
        device: str = "",
        placement: Placement = "packed",
        front: bool = False,
    ) -> Claim:
        """Assign a free slot, or queue the session (FIFO; `front` re-homes ahead of newcomers)."""
        return self._run(
            claim_steps(pool, session, user=user, device=device, placement=placement, front=front)
        )

    def release(self, pool: PoolKeys, session: str) -> tuple[str, int] | None:
        """Free the session's slot (or drop it from the queue); returns the (worker, slot) freed."""
        return self._run(release_steps(pool, session))

    def register(self, pool: PoolKeys, worker: str, slots: int, ttl_ms: int, record: dict[str, Any]) -> int:
        """(Re)register a worker with all slots free; stale assignments to it are dropped."""
        return self._run(register_steps(pool, worker, slots, ttl_ms, record))

    def heartbeat(self, pool: PoolKeys, worker: str, ttl_ms: int) -> tuple[bool, bool]:
        """Extend the worker's lease; returns (still registered, draining)."""
        return self._run(heartbeat_steps(pool, worker, ttl_ms))

    def drain_if_idle(self, pool: PoolKeys, workers: Sequence[str]) -> tuple[str, ...]:
        """Mark each worker draining if it holds no session, atomically; returns those drained."""
        return self._run(drain_if_idle_steps(pool, workers))

    def retire(self, pool: PoolKeys, workers: Sequence[str]) -> tuple[str, ...]:
        """Drain these workers even if busy (a template change): they keep their sessions, take no
        new ones; returns those registered (and now draining)."""
        return self._run(retire_steps(pool, workers))

    def reap(self, pool: PoolKeys) -> list[str]:
        """Remove workers whose heartbeat expired; returns the sessions they held."""
        return self._run(reap_steps(pool))

    def publish(
        self, pool: PoolKeys, worker: str, entries: Sequence[tuple[str, int, bytes]], maxlen: int
    ) -> list[str]:
        """Append each (session, slot, payload) to the session's state stream if the worker still
        holds that slot; returns the sessions it does not hold any more (nothing was written for them)."""
        return self._run(publish_steps(pool, worker, entries, maxlen))

    def status(self, pool: PoolKeys) -> PoolStatus:
        """Workers, their capacity and use, and the queue length: the demand signal."""
        return self._run(status_steps(pool))


class AsyncRegistry:
    """The same operations over `redis.asyncio.Redis` or `redis.asyncio.cluster.RedisCluster`."""

    def __init__(self, client: Any) -> None:
        self._client = client
        self._scripts = {name: client.register_script(src) for name, src in SCRIPTS.items()}

    async def _do(self, op: Op) -> Any:
        if isinstance(op, Script):
            return await self._scripts[op.name](keys=op.keys, args=op.args)
        if isinstance(op, Roster):
            return await self._client.hkeys(op.key)
        return await self._client.hget(op.key, op.session)

    async def _run(self, steps: Steps[T]) -> T:
        try:
            op = next(steps)
            while True:
                op = steps.send(await self._do(op))
        except StopIteration as stop:
            result: T = _finish(stop)
            return result

    async def claim(
        self,
        pool: PoolKeys,
        session: str,
        *,
        user: str = "",
        device: str = "",
        placement: Placement = "packed",
        front: bool = False,
    ) -> Claim:
        """Assign a free slot, or queue the session (FIFO; `front` re-homes ahead of newcomers)."""
        return await self._run(
            claim_steps(pool, session, user=user, device=device, placement=placement, front=front)
        )

    async def release(self, pool: PoolKeys, session: str) -> tuple[str, int] | None:
        """Free the session's slot (or drop it from the queue); returns the (worker, slot) freed."""
        return await self._run(release_steps(pool, session))

    async def register(
        self, pool: PoolKeys, worker: str, slots: int, ttl_ms: int, record: dict[str, Any]
    ) -> int:
        """(Re)register a worker with all slots free; stale assignments to it are dropped."""
        return await self._run(register_steps(pool, worker, slots, ttl_ms, record))

    async def heartbeat(self, pool: PoolKeys, worker: str, ttl_ms: int) -> tuple[bool, bool]:
        """Extend the worker's lease; returns (still registered, draining)."""
        return await self._run(heartbeat_steps(pool, worker, ttl_ms))

    async def drain_if_idle(self, pool: PoolKeys, workers: Sequence[str]) -> tuple[str, ...]:
        """Mark each worker draining if it holds no session, atomically; returns those drained."""
        return await self._run(drain_if_idle_steps(pool, workers))

    async def retire(self, pool: PoolKeys, workers: Sequence[str]) -> tuple[str, ...]:
        """As `Registry.retire`."""
        return await self._run(retire_steps(pool, workers))

    async def reap(self, pool: PoolKeys) -> list[str]:
        """Remove workers whose heartbeat expired; returns the sessions they held."""
        return await self._run(reap_steps(pool))

    async def publish(
        self, pool: PoolKeys, worker: str, entries: Sequence[tuple[str, int, bytes]], maxlen: int
    ) -> list[str]:
        """As `Registry.publish`."""
        return await self._run(publish_steps(pool, worker, entries, maxlen))

    async def status(self, pool: PoolKeys) -> PoolStatus:
        """Workers, their capacity and use, and the queue length: the demand signal."""
        return await self._run(status_steps(pool))

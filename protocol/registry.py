"""The slot registry: atomic Lua scripts over the keys of one pool.

Every change of who holds which slot happens inside one script, so no slot is ever given to two
sessions, however many gateways claim at once. A worker whose heartbeat key has expired is reaped
inside the same scripts before any placement decision: its slots vanish and its sessions are
returned as lost, so they can be re-homed.

`Registry` works with both a `redis.Redis` and a `redis.asyncio.Redis` client: with the asyncio
client every method returns an awaitable of the same result.
"""

from __future__ import annotations

import inspect
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

import msgspec

from protocol.keys import CONTROL_MAXLEN, PoolKeys

T = TypeVar("T")
Placement = Literal["packed", "distributed"]

_REAP = """
local function split(a) local w, s = string.match(a, '^(.*):(%d+)$'); return w, s end
local function reap(base, capacity, used, draining, sessions)
  local dead, any = {}, false
  for _, w in ipairs(redis.call('HKEYS', capacity)) do
    if redis.call('EXISTS', base .. ':alive:' .. w) == 0 then
      dead[w] = true; any = true
      redis.call('HDEL', capacity, w); redis.call('ZREM', used, w); redis.call('SREM', draining, w)
      redis.call('DEL', base .. ':free:' .. w, base .. ':worker:' .. w, base .. ':control:' .. w)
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

# KEYS: capacity used draining queue sessions | ARGV: base session placement user device front maxlen
# (queue:ticket is a counter beside the queue, same hash tag)
_CLAIM = (
    _REAP
    + """
local base, sid, placement = ARGV[1], ARGV[2], ARGV[3]
local lost = reap(base, KEYS[1], KEYS[2], KEYS[3], KEYS[5])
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
  if rank == false then  -- a strictly increasing ticket keeps arrival order (ms clocks tie)
    local ticket = redis.call('INCR', KEYS[4] .. ':ticket')
    if ARGV[6] == '1' then ticket = -ticket end
    redis.call('ZADD', KEYS[4], ticket, sid)
  end
  return {'queued', redis.call('ZRANK', KEYS[4], sid) + 1, redis.call('ZCARD', KEYS[4]), lost}
end
local slot = redis.call('SPOP', base .. ':free:' .. best)
if not slot then return redis.error_reply('registry inconsistent: no free slot on ' .. best) end
redis.call('ZINCRBY', KEYS[2], 1, best)
redis.call('HSET', KEYS[5], sid, best .. ':' .. slot)
redis.call('ZREM', KEYS[4], sid)
redis.call('XADD', base .. ':control:' .. best, 'MAXLEN', '~', ARGV[7], '*',
  'op', 'attach', 'slot', slot, 'session', sid, 'user', ARGV[4], 'device', ARGV[5])
return {'assigned', best, tonumber(slot), lost}
"""
)

# KEYS: capacity used queue sessions | ARGV: base session maxlen
_RELEASE = """
local base, sid = ARGV[1], ARGV[2]
redis.call('ZREM', KEYS[3], sid)
local held = redis.call('HGET', KEYS[4], sid)
if not held then return {} end
redis.call('HDEL', KEYS[4], sid)
local w, s = string.match(held, '^(.*):(%d+)$')
if redis.call('HEXISTS', KEYS[1], w) == 1 then
  redis.call('SADD', base .. ':free:' .. w, s)
  redis.call('ZINCRBY', KEYS[2], -1, w)
  redis.call('XADD', base .. ':control:' .. w, 'MAXLEN', '~', ARGV[3], '*',
    'op', 'detach', 'slot', s, 'session', sid)
end
return {w, tonumber(s)}
"""

# KEYS: capacity used draining sessions | ARGV: base worker slots ttl_ms record-fields...
_REGISTER = """
local base, w, n = ARGV[1], ARGV[2], tonumber(ARGV[3])
redis.call('SET', base .. ':alive:' .. w, '1', 'PX', ARGV[4])
redis.call('HSET', KEYS[1], w, n)
redis.call('ZADD', KEYS[2], 0, w)
redis.call('SREM', KEYS[3], w)
local free = base .. ':free:' .. w
redis.call('DEL', free, base .. ':control:' .. w, base .. ':worker:' .. w)
for i = 0, n - 1 do redis.call('SADD', free, i) end
local all = redis.call('HGETALL', KEYS[4])
for i = 1, #all, 2 do
  if string.match(all[i + 1], '^(.*):%d+$') == w then redis.call('HDEL', KEYS[4], all[i]) end
end
if #ARGV > 4 then redis.call('HSET', base .. ':worker:' .. w, unpack(ARGV, 5)) end
return n
"""

# KEYS: capacity draining | ARGV: base worker ttl_ms  -> {registered, draining}
_HEARTBEAT = """
local base, w = ARGV[1], ARGV[2]
if redis.call('HEXISTS', KEYS[1], w) == 0 then return {0, 0} end
redis.call('SET', base .. ':alive:' .. w, '1', 'PX', ARGV[3])
return {1, redis.call('SISMEMBER', KEYS[2], w)}
"""

# KEYS: capacity used draining queue sessions | ARGV: base  -> {lost sessions}
_REAP_ONLY = _REAP + "return reap(ARGV[1], KEYS[1], KEYS[2], KEYS[3], KEYS[5])\n"

# KEYS: capacity used draining queue | ARGV: base -> {queued, {worker, cap, used, alive, draining}...}
_STATUS = """
local base, out = ARGV[1], {}
local caps = redis.call('HGETALL', KEYS[1])
for i = 1, #caps, 2 do
  local w = caps[i]
  table.insert(out, {w, tonumber(caps[i + 1]), tonumber(redis.call('ZSCORE', KEYS[2], w) or '0'),
    redis.call('EXISTS', base .. ':alive:' .. w), redis.call('SISMEMBER', KEYS[3], w)})
end
return {redis.call('ZCARD', KEYS[4]), out}
"""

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


def _release_reply(reply: Sequence[Any]) -> tuple[str, int] | None:
    return (_s(reply[0]), int(reply[1])) if reply else None


class Registry:
    """Slot claims, releases, worker registration and heartbeats for any pool."""

    def __init__(self, client: Any) -> None:
        self._client = client
        self._scripts = {name: client.register_script(src) for name, src in SCRIPTS.items()}

    def _call(self, name: str, keys: list[str], args: list[Any], parse: Callable[[Any], T]) -> Any:
        reply = self._scripts[name](keys=keys, args=args)
        if inspect.isawaitable(reply):
            return _then(reply, parse)
        return parse(reply)

    def claim(
        self,
        pool: PoolKeys,
        session: str,
        *,
        user: str = "",
        device: str = "",
        placement: Placement = "packed",
        front: bool = False,
    ) -> Claim | Awaitable[Claim]:
        """Assign a free slot, or queue the session (FIFO; `front` re-homes ahead of newcomers)."""
        keys = [pool.capacity, pool.used, pool.draining, pool.queue, pool.sessions]
        args = [pool.base, session, placement, user, device, int(front), CONTROL_MAXLEN]
        return self._call("claim", keys, args, Claim.from_reply)

    def release(self, pool: PoolKeys, session: str) -> tuple[str, int] | Awaitable[Any] | None:
        """Free the session's slot (or drop it from the queue); returns the (worker, slot) freed."""
        keys = [pool.capacity, pool.used, pool.queue, pool.sessions]
        return self._call("release", keys, [pool.base, session, CONTROL_MAXLEN], _release_reply)

    def register(
        self, pool: PoolKeys, worker: str, slots: int, ttl_ms: int, record: dict[str, Any]
    ) -> int | Awaitable[int]:
        """(Re)register a worker with all slots free; stale assignments to it are dropped."""
        fields = [str(x) for kv in record.items() for x in kv]
        keys = [pool.capacity, pool.used, pool.draining, pool.sessions]
        return self._call("register", keys, [pool.base, worker, slots, ttl_ms, *fields], int)

    def heartbeat(self, pool: PoolKeys, worker: str, ttl_ms: int) -> tuple[bool, bool] | Awaitable[Any]:
        """Extend the worker's lease; returns (still registered, draining)."""
        keys = [pool.capacity, pool.draining]
        return self._call("heartbeat", keys, [pool.base, worker, ttl_ms], lambda r: (bool(r[0]), bool(r[1])))

    def reap(self, pool: PoolKeys) -> list[str] | Awaitable[list[str]]:
        """Remove workers whose heartbeat expired; returns the sessions they held."""
        keys = [pool.capacity, pool.used, pool.draining, pool.queue, pool.sessions]
        return self._call("reap", keys, [pool.base], lambda r: [_s(x) for x in r])

    def publish(
        self, pool: PoolKeys, worker: str, entries: Sequence[tuple[str, int, bytes]], maxlen: int
    ) -> list[str] | Awaitable[list[str]]:
        """Append each (session, slot, payload) to the session's state stream if the worker still
        holds that slot; returns the sessions it does not hold any more (nothing was written for them)."""
        keys = [pool.sessions, *(pool.state(sid) for sid, _, _ in entries)]
        packed = _msgpack.encode([(sid, str(slot), p.decode()) for sid, slot, p in entries])  # str: Redis'
        args = [maxlen, worker, packed]  # cmsgpack has no bin type
        return self._call("publish", keys, args, lambda r: [_s(x) for x in r])

    def status(self, pool: PoolKeys) -> PoolStatus | Awaitable[PoolStatus]:
        """Workers, their capacity and use, and the queue length: the demand signal."""
        keys = [pool.capacity, pool.used, pool.draining, pool.queue]
        return self._call("status", keys, [pool.base], PoolStatus.from_reply)


async def _then(reply: Awaitable[Any], parse: Callable[[Any], T]) -> T:
    return parse(await reply)

"""Pairing codes and session members in Redis: atomic scripts, so a code is used at most once.

A code (`keys.pair_code(code)`) holds JSON {user, session, task, region, arm, expires} with a TTL.
`consume` is one Lua script: it checks the user and (when the joining client names one) the session
before it deletes the code, so another user's attempt, or an attempt at another session, neither
joins nor burns the owner's code; an expired code is refused on the gateway's clock even if Redis has
not evicted it yet. Two devices racing with one code: exactly one gets `ok`.

Members (`PoolKeys.members(session)`): "primary" while the first device is there, "arm:<arm>" -> the
connection id of the paired device driving it. `join_arm` takes an arm only while the session still
holds its slot and no other device drives that arm (and says the seq of the arm's latest command, so
the new device's seqs can start above it); `leave` removes a member only while it is still
the holder and returns how many remain, so the last one out releases the slot. Each script touches
one pool's keys (one hash tag) or one code key, so it runs unchanged on Redis Cluster.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from protocol.keys import PoolKeys, pair_code

CODE_ALPHABET = "0123456789ABCDEFGHJKMNPQRSTVWXYZ"  # Crockford base32: no I, L, O, U to misread
CODE_LENGTH = 8  # 40 bits; a connection gets few attempts (gateway.session.MAX_PAIR_FAILURES)
PRIMARY, PRIMARY_HOLDER = "primary", "1"  # the members-hash field (and value) of the first device

_CONSUME = """
local raw = redis.call('GET', KEYS[1])
if not raw then return {'invalid'} end
local ok, rec = pcall(cjson.decode, raw)
if not ok or type(rec) ~= 'table' then redis.call('DEL', KEYS[1]); return {'invalid'} end
if rec.user ~= ARGV[1] then return {'forbidden_user'} end
if ARGV[2] ~= '' and rec.session ~= ARGV[2] then return {'wrong_session'} end
redis.call('DEL', KEYS[1])
if tonumber(rec.expires) == nil or tonumber(rec.expires) <= tonumber(ARGV[3]) then return {'expired'} end
return {'ok', raw}
"""

# KEYS: members, sessions, the arm's command key | ARGV: session, arm, member
_JOIN_ARM = """
local where = redis.call('HGET', KEYS[2], ARGV[1])
if not where then return {'ended'} end
if redis.call('HSETNX', KEYS[1], 'arm:' .. ARGV[2], ARGV[3]) == 0 then return {'taken'} end
local seq, cur = -1, redis.call('GET', KEYS[3])
if cur then
  local ok, c = pcall(cjson.decode, cur)
  if ok and type(c) == 'table' and tonumber(c.seq) then seq = tonumber(c.seq) end
end
return {'ok', where, tostring(seq)}
"""

# KEYS: members | ARGV: field, holder
_LEAVE = """
if redis.call('HGET', KEYS[1], ARGV[1]) == ARGV[2] then redis.call('HDEL', KEYS[1], ARGV[1]) end
return redis.call('HLEN', KEYS[1])
"""


@dataclass(frozen=True)
class PairRecord:
    user: str
    session: str
    task: str
    region: str
    arm: str
    expires: float  # ms since the Unix epoch

    def encode(self) -> str:
        return json.dumps(self.__dict__, separators=(",", ":"))


def _text(value: Any) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


class AsyncPairing:
    """The scripts over an asyncio Redis client (a `redis.asyncio.Redis` or `RedisCluster`)."""

    def __init__(self, redis: Any) -> None:
        self.redis = redis
        self._consume = redis.register_script(_CONSUME)
        self._join_arm = redis.register_script(_JOIN_ARM)
        self._leave = redis.register_script(_LEAVE)

    async def issue(self, code: str, record: PairRecord, ttl_s: float) -> bool:
        """Store a fresh code (False: that code exists already; pick another)."""
        ttl_ms = max(1, int(ttl_s * 1000))
        return bool(await self.redis.set(pair_code(code), record.encode(), px=ttl_ms, nx=True))

    async def consume(
        self, code: str, user: str, session: str | None, now_ms: float
    ) -> tuple[str, dict[str, Any] | None]:
        """(status, record): `ok` uses the code up; else invalid/expired/forbidden_user/wrong_session."""
        reply = await self._consume(keys=[pair_code(code)], args=[user, session or "", now_ms])
        status = _text(reply[0])
        return status, (json.loads(_text(reply[1])) if status == "ok" else None)

    async def join_arm(
        self, pool: PoolKeys, session: str, arm: str, member: str, key: str = ""
    ) -> tuple[str, str, int]:
        """(status, "worker:slot", seq of the arm's latest command or -1): `ok`, `taken` (another
        device drives the arm) or `ended`. `key`: the arm's command key part (`PoolKeys.cmd`)."""
        keys = [pool.members(session), pool.sessions, pool.cmd(session, key)]
        reply = await self._join_arm(keys=keys, args=[session, arm, member])
        status = _text(reply[0])
        if status != "ok":
            return status, "", -1
        return status, _text(reply[1]), int(float(_text(reply[2])))

    async def add_primary(self, pool: PoolKeys, session: str) -> None:
        await self.redis.hset(pool.members(session), PRIMARY, PRIMARY_HOLDER)

    async def leave(self, pool: PoolKeys, session: str, field: str, holder: str) -> int:
        """Remove `field` if `holder` still holds it; how many members remain."""
        return int(await self._leave(keys=[pool.members(session)], args=[field, holder]))

    async def members(self, pool: PoolKeys, session: str) -> dict[str, str]:
        raw = await self.redis.hgetall(pool.members(session))
        return {_text(k): _text(v) for k, v in raw.items()}

"""A dedicated Redis connection for one of the gateway's hot loops (the command flush, a state relay).

Through the client, every call pays redis-py's per-call machinery: a pool checkout and release
(with an `asyncio.timeout` when the pool is a blocking one), the retry wrapper, an event dispatch,
and, because `socket_timeout` is set (redis-py's default is 5 s), an `asyncio.wait_for` Task around
each write and an `asyncio.timeout` around each read. On this machine that is ~140 µs of CPU per MSET
against ~55 µs for the same MSET on a `redis.asyncio.Connection` used directly with no socket
timeout, and the flush runs up to 250 times a second per pool (docs/benchmarks.md, fourth pass).

So a `Lane` owns one `Connection` of the client's own class and settings (host, db, password, TLS,
RESP version ...) but with no socket timeout, and calls it directly: pack, write, read one reply.
Liveness is the lane's own: `watch()` (one task, one wake-up a second) drops the connection when a
call has waited longer than `timeout_s`, which makes the stuck read fail like a dead server's; the
next call reconnects. A connection error leaves the connection closed, so a half-read reply is never
read by the next call. Callers handle errors as they did the client's (log, back off, retry).

Only for a single server: a Redis Cluster client has no one connection (slots move, masters fail
over), so `lane_for` gives None there and the callers keep redis-py's cluster client, which
follows MOVED/ASK and failovers.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any

import hiredis
import redis.asyncio as aioredis
from redis.asyncio.connection import AbstractConnection

log = logging.getLogger("cobalt.gateway")
LANE_TIMEOUT_S = 5.0  # a call unanswered this long has its connection dropped (redis-py's default)


class Lane:
    def __init__(self, client: aioredis.Redis, timeout_s: float = LANE_TIMEOUT_S) -> None:
        pool = client.connection_pool
        kwargs = dict(pool.connection_kwargs)
        connect_timeout = kwargs.get("socket_connect_timeout") or kwargs.get("socket_timeout") or timeout_s
        kwargs.update(socket_timeout=None, socket_connect_timeout=connect_timeout)
        self.conn: AbstractConnection = pool.connection_class(**kwargs)
        self.timeout_s = timeout_s
        self._since: float | None = None  # loop time the call in flight started, None when idle
        self._loop: asyncio.AbstractEventLoop | None = None

    async def call(self, *args: str | bytes | int | float) -> Any:
        """One command and its raw reply (RESP as parsed by redis-py's parser, no response callback).
        Raises redis-py's ConnectionError / ResponseError like the client would. The arguments are
        packed by hiredis (a redis[hiredis] dependency) as they are: str as UTF-8, numbers as text;
        redis-py's packer runs a Python encode per argument (21 µs against 2.6 µs for a 5-command MSET)."""
        conn = self.conn
        loop = self._loop
        if loop is None:
            loop = self._loop = asyncio.get_running_loop()
        self._since = loop.time()
        try:
            await conn.send_packed_command(hiredis.pack_command(args), check_health=False)
            return await conn.read_response()
        except aioredis.ResponseError:
            raise  # a whole reply was read: the connection is still in step
        except BaseException:
            await conn.disconnect(nowait=True)  # never leave a reply half-read for the next call
            raise
        finally:
            self._since = None

    async def check(self) -> bool:
        """Drop the connection if a call has waited past `timeout_s` (True then)."""
        since, loop = self._since, self._loop
        if since is None or loop is None or loop.time() - since <= self.timeout_s:
            return False
        log.warning("redis call unanswered for %.1f s: reconnecting", loop.time() - since)
        await self.conn.disconnect(nowait=True)
        return True

    async def watch(self, period_s: float = 1.0) -> None:
        """Run `check` every `period_s` until cancelled (one task per lane)."""
        while True:
            await asyncio.sleep(period_s)
            await self.check()

    async def close(self) -> None:
        await self.conn.disconnect(nowait=True)


def lane_for(client: Any, timeout_s: float = LANE_TIMEOUT_S) -> Lane | None:
    """A lane beside a single-server client; None for a Redis Cluster client (see the module doc)."""
    if isinstance(client, aioredis.Redis):
        return Lane(client, timeout_s)
    return None

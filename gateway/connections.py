"""The WebSocket loop: one task per client connection, feeding its messages to the session core.

Each raw message goes to `Session.receive`; the effects come back to the gateway to carry out. When
Redis fails while carrying them out the session is told so (`Session.redis_unavailable`) and keeps
its connection; housekeeping retries what must not be lost (releases). A closed connection counts
as `leave` after the disconnect grace period, so a client on a flaky network can come back.

Most messages (commands, pings) need nothing awaited: their effects are a queued reply, a stored
command, a metric. Those run where websockets parsed them (`gateway.inline`), with no task wake per
message. A message whose effects must wait (a claim, a Redis read) leaves the rest of its effects to
the connection's task, and every message after it waits in order behind them: the session core sees
its messages one at a time and in order, as before. While more than `BACKLOG_HIGH` wait, the
connection stops reading until they are down to `BACKLOG_LOW`, like websockets' own queue.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import socket
import time
from collections import deque
from typing import TYPE_CHECKING

import redis
from websockets.asyncio.server import ServerConnection
from websockets.exceptions import ConnectionClosed

from gateway import metrics
from gateway.conn import Conn
from gateway.effects import Effect
from gateway.inline import InlineConnection
from gateway.session import Phase, Session

if TYPE_CHECKING:
    from gateway.server import Gateway

log = logging.getLogger("cobalt.gateway")
SEND_BUFFER_BYTES = 16 * 1024  # per connection, kernel and websockets each: ~2 s of state at 20 Hz
BACKLOG_HIGH, BACKLOG_LOW = 16, 4  # messages waiting behind a slow effect: pause, resume reading


async def serve_connection(gw: Gateway, ws: ServerConnection) -> None:
    session = Session(
        secrets.token_urlsafe(12),
        gw.verifier.verify,
        lambda: gw.catalog,
        lambda: gw.pools,
        gw.gating,
        gw.study,
        gw.assignments,
        pair_ttl_s=gw.settings.pair_code_ttl_s,
    )
    conn = Conn(ws, session)
    gw.conns[conn.session.conn_id] = conn  # by connection: paired devices share a session id
    sock = ws.transport.get_extra_info("socket")
    if sock is not None:  # bound what the kernel holds for a slow client: fresh state beats stale
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
    writer = asyncio.create_task(conn.writer())
    metrics.CONNECTIONS.inc()
    try:
        await _Reader(gw, conn).run()
    except ConnectionClosed:
        pass
    finally:
        metrics.CONNECTIONS.dec()
        await _disconnected(gw, conn)
        writer.cancel()


class _Reader:
    """One connection's messages through its session core, in order (see the module doc)."""

    def __init__(self, gw: Gateway, conn: Conn) -> None:
        self.gw, self.conn = gw, conn
        self.backlog: deque[bytes | list[Effect]] = deque()  # raw messages, or effects left to apply
        self.busy = False  # the task is applying effects: new messages join the backlog
        self.paused = False
        self.lost = False
        self.failure: Exception | None = None  # a bug in the inline path, raised by the task
        self._wake: asyncio.Future[None] | None = None

    def on_message(self, data: bytes) -> None:
        """Called by websockets as each message is parsed."""
        conn = self.conn
        if self.failure is not None:
            return  # the connection is ending
        if self.busy or self.backlog:
            self.backlog.append(data)
            if len(self.backlog) >= BACKLOG_HIGH and not self.paused:
                self.paused = True
                conn.ws.transport.pause_reading()
            self._signal()
            return
        try:
            rest = self.gw.apply_now(conn, self._receive(data))
        except Exception as exc:  # surfaces in the task, which ends the connection as before
            self.failure = exc
            rest = []
        if rest:
            self.backlog.append(rest)
        if rest or self.failure is not None or conn.session.phase is Phase.CLOSED:
            self._signal()

    def _receive(self, data: bytes) -> list[Effect]:
        metrics.MESSAGES.inc()
        return self.conn.session.receive(data, time.time() * 1000.0)

    def on_lost(self) -> None:
        self.lost = True
        self._signal()

    def _signal(self) -> None:
        wake = self._wake
        if wake is not None and not wake.done():
            wake.set_result(None)

    async def run(self) -> None:
        ws, session = self.conn.ws, self.conn.session
        assert isinstance(ws, InlineConnection), "serve the gateway with create_connection=InlineConnection"
        ws.deliver_to(self.on_message, self.on_lost)
        loop = asyncio.get_running_loop()
        while True:
            if self.failure is not None:
                raise self.failure
            if self.backlog:
                self.busy = True
                item = self.backlog.popleft()
                await self._apply(self._receive(item) if isinstance(item, bytes) else item)
                if self.paused and len(self.backlog) <= BACKLOG_LOW:
                    self.paused = False
                    ws.transport.resume_reading()
                if session.phase is Phase.CLOSED:
                    return
                continue
            self.busy = False
            if self.lost or session.phase is Phase.CLOSED:
                return
            self._wake = loop.create_future()
            try:
                await self._wake
            finally:
                self._wake = None

    async def _apply(self, effects: list[Effect]) -> None:
        gw, conn = self.gw, self.conn
        try:
            await gw.apply_all(conn, effects)
        except redis.RedisError as exc:  # the session waits; housekeeping retries
            gw.redis_ok = False
            log.warning("redis unavailable while serving %s: %s", conn.session.id, exc)
            await gw.apply_all(conn, conn.session.redis_unavailable())


async def _disconnected(gw: Gateway, conn: Conn) -> None:
    try:
        if conn.session.phase in (Phase.QUEUED, Phase.ASSIGNED):
            await asyncio.sleep(gw.settings.disconnect_grace_s)
            await gw.apply_all(conn, conn.session.leave())
    except redis.RedisError as exc:  # the release is queued for retry (see RedisSessions.release)
        log.warning("releasing %s after its disconnect: %s", conn.session.id, exc)
    finally:
        gw.conns.pop(conn.session.conn_id, None)

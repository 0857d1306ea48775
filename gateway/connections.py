"""The WebSocket loop: one task per client connection, feeding its messages to the session core.

Each raw message goes to `Session.receive`; the effects come back to the gateway to carry out. When
Redis fails while carrying them out the session is told so (`Session.redis_unavailable`) and keeps
its connection; housekeeping retries what must not be lost (releases). A closed connection counts
as `leave` after the disconnect grace period, so a client on a flaky network can come back.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import socket
import time
from typing import TYPE_CHECKING

import redis
from websockets.asyncio.server import ServerConnection
from websockets.exceptions import ConnectionClosed

from gateway import metrics
from gateway.conn import Conn
from gateway.session import Phase, Session

if TYPE_CHECKING:
    from gateway.server import Gateway

log = logging.getLogger("cobalt.gateway")
SEND_BUFFER_BYTES = 16 * 1024  # per connection, kernel and websockets each: ~2 s of state at 20 Hz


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
        async for raw in ws:
            metrics.MESSAGES.inc()
            effects = conn.session.receive(raw, time.time() * 1000.0)
            if effects:
                try:
                    await gw.apply_all(conn, effects)
                except redis.RedisError as exc:  # the session waits; housekeeping retries
                    gw.redis_ok = False
                    log.warning("redis unavailable while serving %s: %s", conn.session.id, exc)
                    await gw.apply_all(conn, conn.session.redis_unavailable())
            if conn.session.phase is Phase.CLOSED:
                break
    except ConnectionClosed:
        pass
    finally:
        metrics.CONNECTIONS.dec()
        await _disconnected(gw, conn)
        writer.cancel()


async def _disconnected(gw: Gateway, conn: Conn) -> None:
    try:
        if conn.session.phase in (Phase.QUEUED, Phase.ASSIGNED):
            await asyncio.sleep(gw.settings.disconnect_grace_s)
            await gw.apply_all(conn, conn.session.leave())
    except redis.RedisError as exc:  # the release is queued for retry (see RedisSessions.release)
        log.warning("releasing %s after its disconnect: %s", conn.session.id, exc)
    finally:
        gw.conns.pop(conn.session.conn_id, None)

"""The gateway's I/O shell: WebSocket server, Redis client, timers.

It moves data between the client connections, the pure `Session` cores and Redis. Commands are
coalesced: every message only updates a per-pool dict of latest commands, and one MSET per pool per
loop turn writes them (an awaited Redis call per message saturates a core at ~380 clients). State
comes back through one blocking XREAD per pool over all of its local sessions, and goes out through a
bounded per-connection outbox that drops the oldest state when a client cannot keep up.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import mimetypes
import os
import secrets
import signal
import socket
import time
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from http import HTTPStatus
from pathlib import Path
from typing import Any

import msgspec
import redis
import redis.asyncio as aioredis
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from gateway import metrics
from gateway.auth import Revocations, TokenVerifier
from gateway.session import (
    ClaimSlot,
    Close,
    Control,
    Effect,
    Phase,
    Release,
    ReportLatency,
    Send,
    Session,
    StartVideo,
    StopVideo,
    StoreCommand,
)
from protocol.backoff import Backoff
from protocol.keys import CONTROL_MAXLEN, REVOKED, REVOKED_USERS, TASKS, PoolKeys, user_sessions
from protocol.messages import ErrorCode, error_message, session_command_encoder
from protocol.registry import Registry
from protocol.settings import Settings

log = logging.getLogger("cobalt.gateway")
WEB_ROOT = Path(__file__).parent / "web"
OUTBOX_SIZE = 64
SEND_BUFFER_BYTES = 16 * 1024  # per connection, kernel and websockets each: ~2 s of state at 20 Hz
USER_LEASE_MS = 30_000  # a user's session entry outlives a crashed gateway by at most this
MAX_FRAME_BYTES = 256 * 1024  # beyond this websockets closes with 1009; below, oversize gets a typed error
_encode = msgspec.json.Encoder().encode


# Every command message needs its pool's keys: build (and validate) them once per pool, not per message.
pool_keys = functools.lru_cache(maxsize=4096)(PoolKeys)


def now_ms() -> float:
    return time.time() * 1000.0


@dataclass(eq=False)
class Conn:
    ws: ServerConnection
    session: Session
    outbox: asyncio.Queue[str | bytes] = field(default_factory=lambda: asyncio.Queue(OUTBOX_SIZE))
    dropped: int = 0
    joined_at: float = 0.0  # seconds, for the assignment-time histogram

    def push(self, data: str | bytes, droppable: bool = False) -> None:
        """Queue a message; when full, state is dropped oldest-first rather than buffered forever."""
        if self.outbox.full():
            if not droppable:
                with contextlib.suppress(asyncio.QueueEmpty):
                    self.outbox.get_nowait()
            else:
                self.dropped += 1
                metrics.DROPPED.inc()
                return
        self.outbox.put_nowait(data)

    async def writer(self) -> None:
        with contextlib.suppress(ConnectionClosed):
            while True:
                await self.ws.send(await self.outbox.get())

    @property
    def pool(self) -> PoolKeys:
        return pool_keys(self.session.task, self.session.region)


class Gateway:
    def __init__(self, settings: Settings, gateway_id: str | None = None) -> None:
        self.settings = settings
        self.id = gateway_id or f"gw-{os.uname().nodename}-{os.getpid()}"
        # A bounded pool that waits for a free connection: hundreds of clients joining at once must
        # queue for Redis, not fail with "Too many connections".
        pool = aioredis.BlockingConnectionPool.from_url(settings.redis_url, max_connections=64, timeout=10)
        self.redis = aioredis.Redis(connection_pool=pool)
        self.registry = Registry(self.redis)
        self.verifier = TokenVerifier(settings.secret, settings.open_mode)
        self.catalog: dict[str, dict[str, Any]] = {}
        self.conns: dict[str, Conn] = {}
        self.pending: dict[PoolKeys, dict[str, bytes]] = defaultdict(dict)
        self._flush_wanted = asyncio.Event()
        self._relays: dict[PoolKeys, asyncio.Task[None]] = {}
        self._tasks: list[asyncio.Task[None]] = []
        self.redis_ok = False
        self.stopping = False  # draining: no new connections
        self.closed = False  # stopped: background loops end
        self._unreleased: set[tuple[PoolKeys, str, str]] = set()  # releases to retry once Redis is back
        self.media: Any = None  # gateway.media.MediaService, when aiortc is installed

    # ------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        await self.refresh_catalog()
        try:  # imported here: aiortc is heavy, and a gateway without it still serves commands
            from gateway.media import MediaService
        except ImportError as exc:
            log.warning("no video (WebRTC): %s", exc)
        else:
            self.media = MediaService(self.redis, self.settings.ice_servers, self.settings.ice_loopback)
        self._tasks = [
            asyncio.create_task(self._flusher(), name="flusher"),
            asyncio.create_task(self._housekeeping(), name="housekeeping"),
        ]

    async def stop(self) -> None:
        self.closed = True  # loops check it too: redis-py can swallow a cancellation mid-command
        for conn in list(self.conns.values()):
            await self._apply_all(conn, conn.session.leave())
        if self.media is not None:
            await self.media.close()
        for task in [*self._tasks, *self._relays.values()]:
            task.cancel()
        await asyncio.gather(*self._tasks, *self._relays.values(), return_exceptions=True)
        await self.redis.aclose()
        await self.redis.connection_pool.disconnect()

    async def refresh_catalog(self) -> None:
        try:
            raw = await self.redis.hgetall(TASKS)
            self.redis_ok = True
        except Exception as exc:  # Redis down: keep serving what we know, report degraded health
            if self.redis_ok:
                log.warning("redis unavailable: %s", exc)
            self.redis_ok = False
            return
        self.catalog = {k.decode(): msgspec.json.decode(v) for k, v in raw.items()}

    # ------------------------------------------------------------ HTTP
    async def process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        path = request.path.split("?", 1)[0]
        if path == "/ws":
            origin = request.headers.get("Origin")
            if origin is not None and not self._origin_allowed(origin, request.headers.get("Host", "")):
                metrics.ERRORS.labels("origin_refused").inc()
                return _response(HTTPStatus.FORBIDDEN, b"origin not allowed\n", "text/plain")
            if self.stopping:
                return _response(HTTPStatus.SERVICE_UNAVAILABLE, b"shutting down\n", "text/plain")
            return None
        if path == "/healthz":
            body = _encode(
                {
                    "status": "ok" if self.redis_ok else "degraded",
                    "redis": self.redis_ok,
                    "sessions": len(self.conns),
                    "tasks": sorted(self.catalog),
                }
            )
            status = HTTPStatus.OK if self.redis_ok else HTTPStatus.SERVICE_UNAVAILABLE
            return _response(status, body, "application/json")
        if path == "/metrics":
            return _response(HTTPStatus.OK, generate_latest(), CONTENT_TYPE_LATEST)
        if path == "/ice.json":  # the browser's STUN/TURN servers: the same COBALT_ICE_SERVERS
            return _response(HTTPStatus.OK, self.settings.ice_servers.encode(), "application/json")
        return _static(path)

    def _origin_allowed(self, origin: str, host: str) -> bool:
        """Browsers send Origin: refuse pages of other sites (cross-site WebSocket hijacking)."""
        allowed = [o.strip() for o in self.settings.allowed_origins.split(",") if o.strip()]
        if "*" in allowed or origin in allowed:
            return True
        return origin.split("://", 1)[-1] == host  # same origin as the gateway itself

    # ------------------------------------------------------------ connections
    async def handler(self, ws: ServerConnection) -> None:
        conn = Conn(ws, Session(secrets.token_urlsafe(12), self.verifier.verify, lambda: self.catalog))
        self.conns[conn.session.id] = conn
        sock = ws.transport.get_extra_info("socket")
        if sock is not None:  # bound what the kernel holds for a slow client: fresh state beats stale
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
        writer = asyncio.create_task(conn.writer())
        metrics.CONNECTIONS.inc()
        try:
            async for raw in ws:
                metrics.MESSAGES.inc()
                effects = conn.session.receive(raw, now_ms())
                if effects:
                    try:
                        await self._apply_all(conn, effects)
                    except redis.RedisError as exc:  # the session waits; housekeeping retries
                        self.redis_ok = False
                        log.warning("redis unavailable while serving %s: %s", conn.session.id, exc)
                        conn.push(
                            _encode(
                                error_message(
                                    ErrorCode.UNAVAILABLE,
                                    "the platform is briefly "
                                    "unavailable; your session resumes when it is back",
                                )
                            ).decode()
                        )
                if conn.session.phase is Phase.CLOSED:
                    break
        except ConnectionClosed:
            pass
        finally:
            metrics.CONNECTIONS.dec()
            await self._disconnected(conn)
            writer.cancel()

    async def _disconnected(self, conn: Conn) -> None:
        try:
            if conn.session.phase in (Phase.QUEUED, Phase.ASSIGNED):
                await asyncio.sleep(self.settings.disconnect_grace_s)
                await self._apply_all(conn, conn.session.leave())
        except redis.RedisError as exc:  # the release is queued for retry (see _release)
            log.warning("releasing %s after its disconnect: %s", conn.session.id, exc)
        finally:
            self.conns.pop(conn.session.id, None)

    async def _apply_all(self, conn: Conn, effects: Iterable[Effect]) -> None:
        for effect in effects:
            await self._apply(conn, effect)

    async def _apply(self, conn: Conn, effect: Effect) -> None:
        session = conn.session
        if isinstance(effect, Send):
            if effect.message.get("type") == "error":
                metrics.ERRORS.labels(effect.message["code"]).inc()
            conn.push(_encode(effect.message).decode())
        elif isinstance(effect, StoreCommand):
            self.pending[conn.pool][conn.pool.cmd(session.id)] = session_command_encoder.encode(
                effect.command
            )
            self._flush_wanted.set()
        elif isinstance(effect, ClaimSlot):
            await self._claim(conn, effect)
        elif isinstance(effect, Control):
            fields = {"op": effect.op, "slot": session.slot, "session": session.id, **dict(effect.fields)}
            await self.redis.xadd(
                conn.pool.control(session.worker), fields, maxlen=CONTROL_MAXLEN, approximate=True
            )
        elif isinstance(effect, Release):
            await self._release(conn)
        elif isinstance(effect, StartVideo):
            await self._start_video(conn, effect)
        elif isinstance(effect, StopVideo):
            if self.media is not None:
                await self.media.stop(effect.session)
        elif isinstance(effect, ReportLatency):
            for kind, value in (("command_rtt", effect.rtt_ms), ("frame", effect.frame_ms)):
                if value is not None:
                    metrics.LATENCY.labels(effect.task, effect.region, kind).observe(value / 1000.0)
        elif isinstance(effect, Close):
            await asyncio.sleep(0.05)  # let the writer flush the error that explains the close
            await conn.ws.close(effect.code, effect.reason[:120])

    async def _start_video(self, conn: Conn, effect: StartVideo) -> None:
        """Answer the offer (signaling on the same WebSocket); the answer names only its own session."""
        if self.media is None:
            conn.push(_encode(error_message(ErrorCode.UNAVAILABLE, "this gateway has no video")).decode())
            return

        def on_clock(rtp: int, tick: int, rtp_per_tick: int) -> None:
            message = {"type": "frame_clock", "rtp": rtp, "tick": tick, "rtp_per_tick": rtp_per_tick}
            conn.push(_encode(message).decode())

        pool = pool_keys(effect.task, effect.region)
        try:
            sdp = await self.media.start(
                effect.session, pool, effect.worker, effect.slot, effect.sdp, on_clock
            )
        except Exception as exc:
            log.warning("offer of %s failed: %s", effect.session, exc)
            metrics.ERRORS.labels(ErrorCode.UNAVAILABLE).inc()
            conn.push(_encode(error_message(ErrorCode.UNAVAILABLE, f"video: {exc}"[:200])).decode())
            return
        conn.push(_encode({"type": "rtc_answer", "sdp": sdp}).decode())

    async def _claim(self, conn: Conn, effect: ClaimSlot) -> None:
        session, pool = conn.session, pool_keys(effect.task, effect.region)
        if not effect.front and session.identity is not None and not await self._within_user_limit(conn):
            limit = self.settings.max_sessions_per_user
            await self._apply_all(
                conn,
                session.join_refused(
                    ErrorCode.TOO_MANY_SESSIONS,
                    f"{session.identity.user} already has {limit} session(s); leave one first",
                ),
            )
            return
        if not effect.front:
            conn.joined_at = time.time()
            await self.redis.hset(
                pool.session(session.id),
                mapping={
                    "user": session.identity.user if session.identity else "",
                    "device": effect.device,
                    "gateway": self.id,
                    "created": int(now_ms()),
                },
            )
        claim = await self.registry.claim(
            pool,
            session.id,
            user=session.identity.user if session.identity else "",
            device=effect.device,
            placement=self.settings.placement,
            front=effect.front,
        )
        await self._on_claim(conn, claim)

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

    async def _on_claim(self, conn: Conn, claim: Any) -> None:
        if conn.session.phase is not Phase.QUEUED:
            # The join path and the queue promoter may claim the same session at once; the registry
            # answers both with the same slot, so a second answer is no news. Only a session that left
            # while its claim was in flight gets the claim undone.
            if conn.session.phase in (Phase.READY, Phase.CLOSED):
                await self.registry.release(conn.pool, conn.session.id)
            return
        effects = conn.session.claimed(
            claim.status, worker=claim.worker, slot=claim.slot, position=claim.position, length=claim.length
        )
        if claim.status == "assigned":
            metrics.SESSIONS.labels(conn.session.task, conn.session.region).inc()
            metrics.ASSIGN_SECONDS.labels(conn.session.task, conn.session.region).observe(
                max(0.0, time.time() - conn.joined_at)
            )
            self._ensure_relay(conn.pool)
        await self._apply_all(conn, effects)

    async def _release(self, conn: Conn) -> None:
        session, pool = conn.session, conn.pool
        self.pending[pool].pop(pool.cmd(session.id), None)
        user = session.identity.user if session.identity else ""
        try:
            await self._release_in_redis(pool, session.id, user)
        except redis.RedisError:  # never leak the slot: retried by housekeeping
            self._unreleased.add((pool, session.id, user))
            raise

    async def _release_in_redis(self, pool: PoolKeys, sid: str, user: str) -> None:
        freed = await self.registry.release(pool, sid)
        await self.redis.delete(pool.cmd(sid), pool.state(sid), pool.session(sid))
        if user:
            await self.redis.zrem(user_sessions(user), sid)
        if freed is not None:
            metrics.SESSIONS.labels(pool.task, pool.region).dec()

    # ------------------------------------------------------------ background loops
    async def _flusher(self) -> None:
        """One MSET per pool per loop turn carries every command that arrived meanwhile."""
        while not self.closed:
            await self._flush_wanted.wait()
            self._flush_wanted.clear()
            batches, self.pending = self.pending, defaultdict(dict)
            for batch in batches.values():
                if batch:
                    try:
                        await self.redis.mset(batch)
                    except Exception as exc:
                        _reraise_if_cancelled(exc)
                        log.warning("command flush failed: %s", exc)

    def _ensure_relay(self, pool: PoolKeys) -> None:
        task = self._relays.get(pool)
        if task is None or task.done():
            self._relays[pool] = asyncio.create_task(self._relay(pool), name=f"relay {pool.name}")

    async def _relay(self, pool: PoolKeys) -> None:
        """Forward each session's state stream to its client, without re-encoding."""
        last: dict[str, bytes | str] = {}
        client = aioredis.Redis.from_url(self.settings.redis_url)
        backoff = Backoff()
        try:
            while not self.closed:
                local = [
                    c for c in self.conns.values() if c.session.phase is Phase.ASSIGNED and c.pool == pool
                ]
                if not local:
                    await asyncio.sleep(0.05)
                    continue
                streams = {pool.state(c.session.id): last.get(c.session.id, "0-0") for c in local}
                try:
                    reply = await client.xread(streams, block=100, count=32)
                    backoff.reset()
                except Exception as exc:
                    _reraise_if_cancelled(exc)
                    log.warning("state relay for %s: %s", pool.name, exc)
                    await asyncio.sleep(backoff.next())
                    continue
                for key, entries in reply:
                    sid = key.decode().rsplit(":", 1)[1]
                    last[sid] = entries[-1][0]
                    conn = self.conns.get(sid)
                    if conn is None or conn.session.phase is not Phase.ASSIGNED:
                        continue
                    for _, fields in entries:
                        conn.push(fields[b"m"].decode(), droppable=True)
                active = {c.session.id for c in local}
                for sid in [s for s in last if s not in active]:
                    del last[sid]
        finally:
            await client.aclose()

    async def _housekeeping(self) -> None:
        tick = 0
        backoff = Backoff(base=0.25, cap=2.0)
        while not self.closed:
            await asyncio.sleep(0.25)
            tick += 1
            try:
                if tick % 8 == 0 or not self.redis_ok:
                    await self.refresh_catalog()
                if self._unreleased:
                    await self._retry_releases()
                await self._promote_queued(refresh_positions=tick % 4 == 0)
                if tick % 4 == 0:
                    await self._check_assignments()
                    await self._renew_user_leases()
                if tick % 8 == 4:
                    await self._refresh_revocations()
                backoff.reset()
            except Exception as exc:
                _reraise_if_cancelled(exc)
                log.warning("housekeeping: %s", exc)
                self.redis_ok = False
                await asyncio.sleep(backoff.next())

    async def _retry_releases(self) -> None:
        for pool, sid, user in list(self._unreleased):
            await self._release_in_redis(pool, sid, user)
            self._unreleased.discard((pool, sid, user))

    async def _renew_user_leases(self) -> None:
        live = [
            c
            for c in self.conns.values()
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
        self.verifier.revocations = Revocations(
            frozenset(i.decode() for i in ids), {k.decode(): float(v) for k, v in users.items()}
        )
        for conn in list(self.conns.values()):
            ident = conn.session.identity
            if ident is not None and self.verifier.revocations.revoked(ident, ident.issued_at):
                await self._apply_all(
                    conn, conn.session.terminate(ErrorCode.AUTH_REVOKED, "your token was revoked")
                )

    async def drain(self, grace_s: float) -> None:
        """SIGTERM: refuse new clients, tell every client, give them `grace_s` to leave, then close."""
        self.stopping = True
        for conn in list(self.conns.values()):
            conn.push(
                _encode(
                    {
                        "type": "shutdown",
                        "session": conn.session.id,
                        "reason": "gateway shutting down",
                        "reconnect": True,
                        "grace_s": grace_s,
                    }
                ).decode()
            )
        deadline = time.monotonic() + grace_s
        while self.conns and time.monotonic() < deadline:
            await asyncio.sleep(0.1)
        for conn in list(self.conns.values()):
            with contextlib.suppress(Exception):
                await self._apply_all(conn, conn.session.terminate("shutdown", "gateway shutting down"))

    def _by_pool(self, phase: Phase) -> dict[PoolKeys, list[Conn]]:
        groups: dict[PoolKeys, list[Conn]] = defaultdict(list)
        for conn in self.conns.values():
            if conn.session.phase is phase:
                groups[conn.pool].append(conn)
        return groups

    async def _promote_queued(self, refresh_positions: bool) -> None:
        for pool, conns in self._by_pool(Phase.QUEUED).items():
            status = await self.registry.status(pool)
            metrics.QUEUE.labels(pool.task, pool.region).set(status.queued)
            if status.free == 0 and not refresh_positions:
                continue
            for conn in conns:
                claim = await self.registry.claim(pool, conn.session.id, placement=self.settings.placement)
                await self._on_claim(conn, claim)

    async def _check_assignments(self) -> None:
        """Re-home sessions whose worker died (its heartbeat expired and the registry reaped it)."""
        for pool, conns in self._by_pool(Phase.ASSIGNED).items():
            await self.registry.reap(pool)
            held = await self.redis.hmget(pool.sessions, [c.session.id for c in conns])
            for conn, where in zip(conns, held, strict=True):
                if where is None and conn.session.phase is Phase.ASSIGNED:
                    log.info("session %s lost its worker %s; re-homing", conn.session.id, conn.session.worker)
                    metrics.SESSIONS.labels(pool.task, pool.region).dec()
                    metrics.REHOMED.labels(pool.task, pool.region).inc()
                    await self._apply_all(conn, conn.session.lost("worker_lost"))


def _reraise_if_cancelled(exc: BaseException) -> None:
    """redis-py can turn a cancellation in the middle of a command into a connection error; a loop
    that retries on errors must still stop when its task is cancelled."""
    task = asyncio.current_task()
    if task is not None and task.cancelling():
        raise asyncio.CancelledError() from exc


def _response(status: HTTPStatus, body: bytes, content_type: str) -> Response:
    headers = Headers(
        [("Content-Type", content_type), ("Content-Length", str(len(body))), ("Cache-Control", "no-store")]
    )
    return Response(status.value, status.phrase, headers, body)


def _static(path: str) -> Response:
    rel = "index.html" if path in ("", "/") else path.lstrip("/")
    target = (WEB_ROOT / rel).resolve()
    if WEB_ROOT.resolve() not in target.parents or not target.is_file():
        return _response(HTTPStatus.NOT_FOUND, b"not found\n", "text/plain")
    ctype = mimetypes.guess_type(target.name)[0] or "application/octet-stream"
    return _response(HTTPStatus.OK, target.read_bytes(), ctype)


async def run(
    settings: Settings,
    host: str,
    port: int,
    ready: asyncio.Event | None = None,
    stop: asyncio.Event | None = None,
) -> None:
    gateway = Gateway(settings)
    await gateway.start()
    async with serve(
        gateway.handler,
        host,
        port,
        process_request=gateway.process_request,
        compression=None,
        max_size=MAX_FRAME_BYTES,
        write_limit=SEND_BUFFER_BYTES,
        ping_interval=20,
        ping_timeout=20,
    ):
        log.info("gateway %s listening on ws://%s:%d/ws", gateway.id, host, port)
        stop = stop or asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, stop.set)
        if ready is not None:
            ready.set()
        await stop.wait()
        log.info("gateway %s draining %d connection(s)", gateway.id, len(gateway.conns))
        await gateway.drain(settings.shutdown_grace_s)
    await gateway.stop()

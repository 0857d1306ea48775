"""The gateway's I/O shell: it wires the session cores to their parts and carries out their effects.

The parts, one concern each: `gateway.routes` (HTTP), `gateway.connections` (the WebSocket loop;
`gateway.inline` hands it each message as websockets parses it), `gateway.bus` (the Redis side of
sessions: claims, releases, command flush, state relay, housekeeping), `gateway.conn` (a
connection's bounded outbox), `gateway.media` (WebRTC). Every client message is built by the
session core (`gateway.session`) as a typed struct of protocol/messages.py; `apply` only encodes and
queues it, and counts every error in one place; `apply_now` carries out, at once, the effects that
need nothing awaited.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import signal
import time
from collections.abc import Iterable
from typing import Any

from websockets.asyncio.server import ServerConnection, serve

from gateway import metrics
from gateway.auth import TokenVerifier
from gateway.bus import RedisSessions
from gateway.conn import Conn, pool_keys
from gateway.connections import SEND_BUFFER_BYTES, serve_connection
from gateway.effects import (
    Assignment,
    ClaimSlot,
    ClearCommands,
    Close,
    ConsumePairCode,
    Control,
    Effect,
    FollowState,
    IssuePairCode,
    JoinArm,
    LeaveMember,
    LoadConsent,
    LoadProfile,
    LoadProgress,
    MembersChanged,
    RefreshCatalog,
    Release,
    ReportLatency,
    Send,
    StartVideo,
    StopVideo,
    StoreCommand,
    StoreConsent,
    StoreSurvey,
    UndoClaim,
)
from gateway.gating import load_policy
from gateway.inline import InlineConnection
from gateway.routes import Health, Routes
from protocol import survey
from protocol.bus import connect_async
from protocol.keys import CONTROL_MAXLEN, user_consent, user_profile, user_surveys
from protocol.local import GATEWAY_CLOSE_S
from protocol.messages import server_message_encoder
from protocol.profile import decode_profile
from protocol.registry import AsyncRegistry, Claim
from protocol.settings import Settings
from protocol.streams import ControlMessage
from protocol.study import assign, load_study

log = logging.getLogger("cobalt.gateway")
MAX_FRAME_BYTES = 256 * 1024  # beyond this websockets closes with 1009; below, oversize gets a typed error
_encode = server_message_encoder.encode

__all__ = ["Conn", "Gateway", "run"]


class Gateway:
    def __init__(self, settings: Settings, gateway_id: str | None = None) -> None:
        self.settings = settings
        self.id = gateway_id or f"gw-{os.uname().nodename}-{os.getpid()}"
        # A bounded pool that waits for a free connection: hundreds of clients joining at once must
        # queue for Redis, not fail with "Too many connections".
        self.redis = connect_async(settings.redis_url, max_connections=64)
        self.registry = AsyncRegistry(self.redis)
        self.verifier = TokenVerifier(settings.secret, settings.open_mode)
        self.catalog: dict[str, dict[str, Any]] = {}
        self.pools: dict[str, frozenset[str]] = {}  # task -> regions a worker serves it in
        self.gating = load_policy(settings.gating_file)  # a malformed policy stops the gateway here
        self.study = load_study(settings.study_file)  # so does a malformed study
        self.assignments = assign(self.study) if self.study is not None else {}
        self.conns: dict[str, Conn] = {}
        self.redis_ok = False
        metrics.REDIS_UP.set_function(lambda: float(self.redis_ok))  # read on each scrape
        self.stopping = False  # draining: no new connections
        self.closed = False  # stopped: background loops end
        self.bus = RedisSessions(self)
        self.routes = Routes(settings, self.health, lambda: self.catalog)
        self._tasks: list[asyncio.Task[None]] = []
        self.media: Any = None  # gateway.media.MediaService, when aiortc is installed

    def health(self) -> Health:
        return Health(self.redis_ok, len(self.conns), sorted(self.catalog), not self.stopping)

    # ------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        await self.bus.refresh_catalog()
        try:  # imported here: aiortc is heavy, and a gateway without it still serves commands
            from gateway.ice import parse_turn
            from gateway.media import MediaService
        except ImportError as exc:
            log.warning("no video (WebRTC): %s", exc)
        else:
            s = self.settings
            turn = parse_turn(s.turn_urls, s.turn_secret, s.turn_ttl_s)
            self.media = MediaService(self.redis, s.ice_servers, s.ice_loopback, turn=turn)
        self._tasks = [
            asyncio.create_task(self.bus.flusher(), name="flusher"),
            asyncio.create_task(self.bus.housekeeping(), name="housekeeping"),
        ]

    async def stop(self) -> None:
        self.closed = True  # loops check it too: redis-py can swallow a cancellation mid-command
        for conn in list(self.conns.values()):
            await self.apply_all(conn, conn.session.leave())
        if self.media is not None:
            await self.media.close()
        relays = list(self.bus.relays.values())
        for task in [*self._tasks, *relays]:
            task.cancel()
        await asyncio.gather(*self._tasks, *relays, return_exceptions=True)
        await self.redis.aclose()
        if (pool := getattr(self.redis, "connection_pool", None)) is not None:  # a cluster has none
            await pool.disconnect()

    async def drain(self, grace_s: float) -> None:
        """SIGTERM: refuse new clients, tell every client, give them `grace_s` to leave, then close."""
        self.stopping = True
        for conn in list(self.conns.values()):
            await self.apply_all(conn, conn.session.draining("gateway shutting down", grace_s))
        deadline = time.monotonic() + grace_s
        while self.conns and time.monotonic() < deadline:
            await asyncio.sleep(0.1)
        # All at once: a client that does not answer the close holds its own close (websockets'
        # close timeout), not every later client's, so the sessions are released within one timeout.
        await asyncio.gather(
            *(
                self.apply_all(conn, conn.session.terminate("shutdown", "gateway shutting down"))
                for conn in list(self.conns.values())
            ),
            return_exceptions=True,
        )

    async def handler(self, ws: ServerConnection) -> None:
        await serve_connection(self, ws)

    async def _on_claim(self, conn: Conn, claim: Claim) -> None:
        await self.bus.on_claim(conn, claim)

    # ------------------------------------------------------------ carrying out effects
    async def apply_all(self, conn: Conn, effects: Iterable[Effect]) -> None:
        for effect in effects:
            await self.apply(conn, effect)

    def apply_now(self, conn: Conn, effects: list[Effect]) -> list[Effect]:
        """Carry out the leading effects that need nothing awaited; returns the rest, from the first
        that does (for the connection's task: gateway.connections)."""
        for i, effect in enumerate(effects):
            if not self._apply_sync(conn, effect):
                return effects[i:]
        return []

    def _apply_sync(self, conn: Conn, effect: Effect) -> bool:
        """Carry out `effect` if it needs nothing awaited (True), else leave it (False)."""
        if isinstance(effect, Send):
            code = effect.error_code
            if code is not None:
                metrics.count_error(code)
            conn.push(_encode(effect.msg), vital=effect.vital)
        elif isinstance(effect, StoreCommand):
            self.bus.store(conn, effect.command, effect.arm)
        elif isinstance(effect, Assignment):
            self.bus.assigned(conn, effect.task, effect.region)
        elif isinstance(effect, FollowState):
            self.bus.follow(conn)
        elif isinstance(effect, ReportLatency):
            for kind, value in (("command_rtt", effect.rtt_ms), ("frame", effect.frame_ms)):
                if value is not None:
                    metrics.LATENCY.labels(effect.task, effect.region, kind).observe(value / 1000.0)
        else:
            return False
        return True

    async def apply(self, conn: Conn, effect: Effect) -> None:
        if self._apply_sync(conn, effect):
            return
        session = conn.session
        if isinstance(effect, ClaimSlot):
            await self.bus.claim(conn, effect)
        elif isinstance(effect, UndoClaim):
            await self.bus.undo_claim(conn)
        elif isinstance(effect, Control):
            worker, slot, sid = effect.target or (session.worker, session.slot, session.id)
            msg = ControlMessage(effect.op, slot, sid, **dict(effect.fields))
            await self.redis.xadd(
                conn.pool.control(worker), msg.fields(), maxlen=CONTROL_MAXLEN, approximate=True
            )
        elif isinstance(effect, Release):
            await self.bus.release(conn, effect.session)
        elif isinstance(effect, IssuePairCode):
            await self.bus.issue_pair_code(conn, effect)
        elif isinstance(effect, ConsumePairCode):
            await self.bus.consume_pair_code(conn, effect)
        elif isinstance(effect, JoinArm):
            await self.bus.join_arm(conn, effect)
        elif isinstance(effect, LeaveMember):
            remaining = await self.bus.pairing.leave(conn.pool, effect.session, effect.field, effect.member)
            await self.apply_all(conn, session.member_left(remaining, effect.session))
        elif isinstance(effect, MembersChanged):
            await self.bus.members_changed(conn.pool, effect.session)
        elif isinstance(effect, ClearCommands):
            await self.bus.clear_commands(conn.pool, effect.session, effect.arms)
        elif isinstance(effect, RefreshCatalog):
            await self.bus.refresh_for(conn)
        elif isinstance(effect, StartVideo):
            await self._start_video(conn, effect)
        elif isinstance(effect, StopVideo):
            if self.media is not None:
                await self.media.stop(effect.session)
        elif isinstance(effect, LoadProfile):
            raw = await self.redis.hgetall(user_profile(effect.user))
            await self.apply_all(conn, session.profile_loaded(decode_profile(raw)))
        elif isinstance(effect, LoadProgress):
            raw = await self.redis.hgetall(user_profile(effect.user))
            await self.apply_all(conn, session.progress_loaded(effect.device, decode_profile(raw)))
        elif isinstance(effect, StoreSurvey):  # stored before it is confirmed: an unconfirmed one is resent
            await self.redis.rpush(user_surveys(effect.record.user), survey.encode(effect.record))
            await self.apply_all(conn, session.survey_stored(effect.record))
        elif isinstance(effect, LoadConsent):
            given = await self.redis.hexists(user_consent(effect.user), effect.study)
            await self.apply_all(conn, session.consent_loaded(bool(given)))
        elif isinstance(effect, StoreConsent):  # stored before it is confirmed, like the answers
            record = json.dumps({"t": effect.t, "text": effect.text})
            await self.redis.hset(user_consent(effect.user), effect.study, record)
            await self.apply_all(conn, session.consent_stored(effect.study))
        elif isinstance(effect, Close):
            await asyncio.sleep(0.05)  # let the writer flush the error that explains the close
            await conn.ws.close(effect.code, effect.reason[:120])

    async def _start_video(self, conn: Conn, effect: StartVideo) -> None:
        """Answer the offer (signaling on the same WebSocket); the answer names only its own session."""
        session = conn.session
        if self.media is None:
            await self.apply_all(conn, session.video_unavailable())
            return

        def on_clock(rtp: int, tick: int, rtp_per_tick: int) -> None:
            for sent in session.frame_clock(rtp, tick, rtp_per_tick):
                if isinstance(sent, Send):
                    conn.push(_encode(sent.msg))

        pool = pool_keys(effect.task, effect.region)
        try:
            sdp = await self.media.start(
                effect.session, pool, effect.worker, effect.slot, effect.sdp, on_clock, effect.viewer or None
            )
        except Exception as exc:
            log.warning("offer of %s failed: %s", effect.session, exc)
            await self.apply_all(conn, session.video_failed(str(exc)))
            return
        await self.apply_all(conn, session.video_answered(sdp))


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
        process_request=gateway.routes.process_request,
        compression=None,
        create_connection=InlineConnection,
        max_size=MAX_FRAME_BYTES,
        write_limit=SEND_BUFFER_BYTES,
        ping_interval=20,
        ping_timeout=20,
        close_timeout=GATEWAY_CLOSE_S,  # what a local platform allows a stopping gateway for it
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

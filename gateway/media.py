"""Media service: one aiortc peer connection per viewer, passing the worker's H.264 through.

The worker encodes each session once (libx264) and XADDs every access unit to the session's frames
stream; here a `FrameTrack` reads that stream and hands `av.Packet`s to aiortc, which only
packetizes them (its pre-encoded path: no decoding, no re-encoding; ~3.5 % of a core per viewer,
measured). It runs in the gateway's asyncio loop and is driven by `StartVideo`/`StopVideo` effects.

Three facts about aiortc 1.16 shape it (docs/protocol.md, "Video"):
- DTLS is capped at 1.2: cryptography 51's OpenSSL negotiates DTLS 1.3 with a post-quantum key
  share, a ~1650-byte ClientHello that aiortc splits over two datagrams, and the handshake never
  completes. The cap is applied on import (chosen over pinning an older cryptography: it keeps the
  security fixes and works with every version; tested aiortc↔aiortc and aiortc↔Chromium).
- The H.264 codec preference must be set after addTrack and before setRemoteDescription, else the
  browser's first codec (VP8) wins silently, and VP8 would need re-encoding.
- For pre-encoded input aiortc cannot honour PLI/FIR itself, so the sender's keyframe hook is
  relayed to the worker as a control-stream `keyframe` (rate limited); the worker also sends an IDR
  every GOP (2 s), which covers a relay that is lost.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import deque
from collections.abc import Awaitable, Callable
from fractions import Fraction
from typing import Any

import av
import redis.asyncio as aioredis
from aiortc import (
    RTCConfiguration,
    RTCIceServer,
    RTCPeerConnection,
    RTCRtpSender,
    RTCSessionDescription,
)
from aiortc import rtcdtlstransport as _dtls
from aiortc.mediastreams import MediaStreamTrack

from gateway.ice import TurnConfig, servers, static_servers
from protocol.keys import CONTROL_MAXLEN, PoolKeys
from protocol.streams import ControlMessage, FrameEntry

log = logging.getLogger("cobalt.gateway.media")
VIDEO_TIME_BASE = Fraction(1, 90_000)
KEYFRAME_MIN_INTERVAL_S = 0.5  # PLI storms from a lossy link must not turn every frame into an IDR
KEYFRAME_RETRY_S = 1.0  # no IDR yet for a new viewer: ask again
DTLS1_2_VERSION = 0xFEFD


# ---------------------------------------------------------------- aiortc fixes
def cap_dtls_at_1_2() -> None:
    """Make aiortc's DTLS contexts negotiate at most DTLS 1.2 (idempotent; see the module doc)."""
    cert_cls = _dtls.RTCCertificate
    if getattr(cert_cls, "_cobalt_dtls12", False):
        return
    original = cert_cls._create_ssl_context

    def create_ssl_context(self: Any, srtp_profiles: Any) -> Any:
        ctx = original(self, srtp_profiles)
        ctx.set_max_proto_version(DTLS1_2_VERSION)
        return ctx

    cert_cls._create_ssl_context = create_ssl_context  # type: ignore[method-assign]
    cert_cls._cobalt_dtls12 = True  # type: ignore[attr-defined]


def use_loopback_host_candidates() -> None:
    """Tests only (COBALT_ICE_LOOPBACK=1): aioice leaves 127.0.0.1 out of its host candidates, so in a
    loopback-only network namespace the answer would carry none and ICE could never connect."""
    import aioice.ice

    aioice.ice.get_host_addresses = lambda use_ipv4, use_ipv6: ["127.0.0.1"]


cap_dtls_at_1_2()


def parse_ice_servers(raw: str) -> list[RTCIceServer]:
    """COBALT_ICE_SERVERS: a JSON list of {urls, username?, credential?} (STUN/TURN); default none.

    An explicit empty list matters: given no configuration aiortc adds a public Google STUN server.
    """
    return _rtc(static_servers(raw))


def _rtc(items: list[dict[str, Any]]) -> list[RTCIceServer]:
    return [RTCIceServer(i["urls"], i.get("username"), i.get("credential")) for i in items]


# ---------------------------------------------------------------- the track
class FrameTrack(MediaStreamTrack):
    """Video track of one session: each `recv()` is the next access unit of its frames stream.

    It starts at the first keyframe after it begins reading (earlier delta frames are undecodable
    for a new viewer) and asks the worker for one at once, then again every second until it comes.
    """

    kind = "video"

    def __init__(
        self,
        redis: aioredis.Redis,
        stream: str,
        request_keyframe: Callable[[str], Awaitable[None]],
        on_clock: Callable[[int, int, int], None] | None = None,
    ) -> None:
        super().__init__()
        self._redis, self._stream = redis, stream
        self._request_keyframe = request_keyframe
        self._on_clock = on_clock
        self._last_id: bytes | str = "$"
        self._pending: deque[dict[bytes, bytes]] = deque()
        self._need_key = True
        self._asked_at = 0.0
        self.sender: RTCRtpSender | None = None
        self._first: tuple[int, int] | None = None  # (tick, pts) of the first frame sent
        self.frames = 0
        self.keyframes = 0
        self.started_at = 0.0
        self.first_frame_at = 0.0

    async def _ask(self, why: str) -> None:
        now = time.monotonic()
        if now - self._asked_at < KEYFRAME_MIN_INTERVAL_S:
            return
        self._asked_at = now
        with contextlib.suppress(Exception):  # a Redis hiccup must not end the stream
            await self._request_keyframe(why)

    def pli(self) -> None:
        """The viewer lost its reference picture (PLI/FIR from the browser)."""
        asyncio.get_running_loop().create_task(self._ask("pli"))

    def _report_clock(self) -> None:
        """Tell the client which RTP timestamp is which tick, once the first frame is on the wire.

        aiortc adds a random origin to our pts; the sender's last RTP timestamp after the first
        frame gives it. The browser then maps each displayed frame (rVFC `rtpTimestamp`) to its
        tick, and through the state messages to the command seq it shows.
        """
        if self._first is None or self._on_clock is None or self.sender is None:
            return
        rtp = getattr(self.sender, "_RTCRtpSender__rtp_timestamp", None)  # private: absent -> no clock
        tick, pts = self._first
        self._on_clock, callback = None, self._on_clock
        if isinstance(rtp, int):
            callback(rtp, tick, max(1, pts // tick) if tick > 0 else 4500)

    async def recv(self) -> av.Packet:
        if not self.started_at:
            self.started_at = time.monotonic()
            await self._ask("attach")
        if self.frames == 1:
            self._report_clock()
        while True:
            while self._pending:
                frame = FrameEntry.from_fields(self._pending.popleft())
                if frame is None or (self._need_key and not frame.keyframe):
                    continue
                self._need_key = False
                return self._packet(frame)
            try:
                reply = await self._redis.xread({self._stream: self._last_id}, block=1000, count=16)
            except (ConnectionError, aioredis.RedisError) as exc:
                log.warning("frames %s: %s", self._stream, exc)
                await asyncio.sleep(0.5)
                continue
            for _, entries in reply or []:
                for entry_id, fields in entries:
                    self._last_id = entry_id
                    self._pending.append(fields)
            if self._need_key and time.monotonic() - self._asked_at > KEYFRAME_RETRY_S:
                await self._ask("no keyframe yet")

    def _packet(self, frame: FrameEntry) -> av.Packet:
        packet = av.Packet(frame.data)
        packet.pts = packet.dts = frame.pts
        packet.time_base = VIDEO_TIME_BASE
        if self._first is None:
            self._first = (frame.tick, frame.pts)
            self.first_frame_at = time.monotonic()
        self.frames += 1
        self.keyframes += frame.keyframe
        return packet


# ---------------------------------------------------------------- the service
class Viewer:
    def __init__(self, pc: RTCPeerConnection, track: FrameTrack) -> None:
        self.pc, self.track = pc, track


class MediaService:
    """Peer connections of this gateway's viewers, keyed by session id (paired devices: their own id)."""

    def __init__(
        self,
        redis: aioredis.Redis,
        ice_servers: str = "[]",
        loopback: bool = False,
        turn: TurnConfig | None = None,
    ) -> None:
        self.redis = redis
        self.static = static_servers(ice_servers)
        self.ice_servers = _rtc(self.static)
        self.turn = turn  # with TURN, each peer connection gets freshly minted credentials
        if loopback:
            use_loopback_host_candidates()
        self.viewers: dict[str, Viewer] = {}

    async def start(
        self,
        session: str,
        pool: PoolKeys,
        worker: str,
        slot: int,
        sdp: str,
        on_clock: Callable[[int, int, int], None] | None = None,
        viewer_id: str | None = None,
    ) -> str:
        """Answer a browser's offer with this session's video; returns the answer SDP. `viewer_id`:
        the viewer's own key when several devices of one session watch it (paired devices)."""
        key = viewer_id or session
        await self.stop(key)

        async def request_keyframe(why: str) -> None:
            log.debug("keyframe for %s (%s)", session, why)
            await self.redis.xadd(
                pool.control(worker),
                ControlMessage("keyframe", slot, session, why=why).fields(),
                maxlen=CONTROL_MAXLEN,
                approximate=True,
            )

        ice = (
            self.ice_servers
            if self.turn is None
            else _rtc(servers(self.static, self.turn, "gateway", time.time()))
        )
        pc = RTCPeerConnection(RTCConfiguration(iceServers=ice))
        track = FrameTrack(self.redis, pool.frames(session), request_keyframe, on_clock)
        viewer = Viewer(pc, track)
        self.viewers[key] = viewer
        try:
            sender = pc.addTrack(track)
            track.sender = sender
            _relay_pli(sender, track)
            transceiver = next(t for t in pc.getTransceivers() if t.sender is sender)
            codecs = RTCRtpSender.getCapabilities("video").codecs
            transceiver.setCodecPreferences(
                [c for c in codecs if c.mimeType == "video/H264"]
                + [c for c in codecs if c.mimeType == "video/rtx"]
            )

            @pc.on("connectionstatechange")
            async def on_state() -> None:
                log.info("viewer %s: %s", session, pc.connectionState)
                if pc.connectionState in ("failed", "closed") and self.viewers.get(key) is viewer:
                    await self.stop(key)

            await pc.setRemoteDescription(RTCSessionDescription(sdp=sdp, type="offer"))
            await pc.setLocalDescription(await pc.createAnswer())
        except Exception:
            await self.stop(key)
            raise
        if "H264" not in pc.localDescription.sdp:
            await self.stop(key)
            raise ValueError("the browser offered no H.264 (the worker's codec); no video")
        return pc.localDescription.sdp

    async def stop(self, session: str) -> None:
        viewer = self.viewers.pop(session, None)
        if viewer is not None:
            viewer.track.stop()
            await viewer.pc.close()

    async def close(self) -> None:
        for session in list(self.viewers):
            await self.stop(session)


def _relay_pli(sender: RTCRtpSender, track: FrameTrack) -> None:
    """aiortc turns PLI/FIR into `_send_keyframe()`, a flag only its own encoder reads: forward it."""
    original = getattr(sender, "_send_keyframe", None)
    if original is None:  # a future aiortc: periodic IDRs from the worker still cover it
        return

    def send_keyframe() -> None:
        original()
        track.pli()

    sender._send_keyframe = send_keyframe  # type: ignore[method-assign]

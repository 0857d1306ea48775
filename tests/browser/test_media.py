"""The media service without a browser: aiortc's own client receives the passed-through H.264.

Fast (~3 s) and needs no Chromium: it checks the DTLS 1.2 cap (the handshake never completes
without it here), H.264 chosen over the offer's VP8, the keyframe asked at attach, the RTP clock
anchor, and decoded frames. Loopback ICE (aioice patched to 127.0.0.1) works outside a namespace
because both ends are aiortc in this process.
"""

from __future__ import annotations

import asyncio
import json
import time

import pytest
import redis
import redis.asyncio as aioredis

pytest.importorskip("aiortc")

from aiortc import RTCConfiguration, RTCPeerConnection, RTCSessionDescription

from gateway.media import MediaService, parse_ice_servers
from protocol.keys import PoolKeys
from tests.browser.synthetic_video import SyntheticVideo

POOL = PoolKeys("lift", "local")


def test_ice_servers_setting() -> None:
    assert parse_ice_servers("[]") == []
    turn = {"urls": "turn:t.example:3478", "username": "u", "credential": "c"}
    (s,) = parse_ice_servers(json.dumps([turn]))
    assert s.urls == "turn:t.example:3478" and s.username == "u" and s.credential == "c"
    with pytest.raises(ValueError):
        parse_ice_servers('{"urls": "stun:x"}')


async def _fake_worker_states(url: str, session: str, stop: asyncio.Event) -> None:
    """What a worker's tick loop writes: one state per tick; the synthetic video turns each into a frame."""
    r = aioredis.Redis.from_url(url)
    tick = 100
    while not stop.is_set():
        tick += 1
        state = {
            "type": "state",
            "session": session,
            "tick": tick,
            "seq": tick - 100,
            "t_applied": time.time() * 1000,
            "ee": {"p": [0.01 * (tick % 10), 0, 0.1]},
            "gripper": 1,
        }
        await r.xadd(POOL.state(session), {"m": json.dumps(state)}, maxlen=64)
        await asyncio.sleep(0.05)
    await r.aclose()


async def test_aiortc_client_decodes_passed_through_h264(redis_url: str) -> None:
    session, worker = "s1", "w1"
    video = SyntheticVideo(redis_url, POOL, session, worker).start()
    stop = asyncio.Event()
    feeder = asyncio.create_task(_fake_worker_states(redis_url, session, stop))
    r = aioredis.Redis.from_url(redis_url)
    media = MediaService(r, "[]", loopback=True)
    client = RTCPeerConnection(RTCConfiguration(iceServers=[]))
    clocks: list[tuple[int, int, int]] = []
    try:
        client.addTransceiver("video", direction="recvonly")  # offers VP8 first, like Chromium
        await client.setLocalDescription(await client.createOffer())
        answer = await media.start(
            session, POOL, worker, 3, client.localDescription.sdp, lambda *c: clocks.append(c)
        )
        assert "H264" in answer and "VP8" not in answer
        got: asyncio.Future = asyncio.get_running_loop().create_future()
        client.on("track", lambda track: got.done() or got.set_result(track))
        await client.setRemoteDescription(RTCSessionDescription(answer, "answer"))
        track = await asyncio.wait_for(got, 5)
        t0 = time.monotonic()
        frames = [await asyncio.wait_for(track.recv(), 5) for _ in range(5)]
        first_frame_s = media.viewers[session].track.first_frame_at - media.viewers[session].track.started_at
        assert all(f.width == 128 for f in frames)
        print(f"aiortc client: 5 frames in {time.monotonic() - t0:.2f} s, first after {first_frame_s:.3f} s")
        assert video.keyframe_requests >= 1  # asked at attach
        ops = redis.Redis.from_url(redis_url).xrange(POOL.control(worker))
        assert any(f[b"op"] == b"keyframe" and f[b"slot"] == b"3" for _, f in ops)
        assert clocks and clocks[0][2] == 4500 and clocks[0][1] > 100
        await media.stop(session)
        assert session not in media.viewers
    finally:
        stop.set()
        await feeder
        video.stop()
        await client.close()
        await media.close()
        await r.aclose()

"""Video end to end on the worker side: a real worker (COBALT_VIDEO=128) and gateway, frames in Redis."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Iterator

import av
import pytest
import redis

from protocol.keys import CONTROL_MAXLEN, PoolKeys
from tests.conftest import RedisServer
from tests.integration.conftest import Client, Platform, make_platform

POOL = PoolKeys("lift", "local")


@pytest.fixture(scope="module")
def video_platform(redis_server: RedisServer) -> Iterator[Platform]:
    plat = make_platform(redis_server)
    plat.start_worker("w1", 2, extra_env={"COBALT_VIDEO": "128"})
    plat.wait_workers(1)
    plat.start_gateway()
    yield plat
    plat.stop()


async def drive(c: Client) -> None:
    """Sway the device along y at 20 Hz, so the frames show motion."""
    k = 0
    while True:
        k += 1
        await c.pose([0.0, 0.05 * ((k // 10) % 2), 0.0])
        await asyncio.sleep(0.05)


def frames(r: redis.Redis, session: str, after: bytes = b"-") -> list[tuple[bytes, dict[bytes, bytes]]]:
    start = b"(" + after if after != b"-" else after
    return r.xrange(POOL.frames(session), min=start)


async def wait_frames(r: redis.Redis, session: str, after: bytes, n: int, timeout: float = 10) -> list:
    async def loop() -> list:
        while len(got := frames(r, session, after)) < n:
            await asyncio.sleep(0.02)
        return got

    return await asyncio.wait_for(loop(), timeout)


async def test_frames_arrive_at_20fps_start_with_a_keyframe_and_decode(video_platform: Platform) -> None:
    r = redis.Redis.from_url(video_platform.redis_url)
    c = await Client.connect(video_platform.ws_url)
    await c.hello()
    assigned = await c.join()
    assert assigned["type"] == "assigned"
    session, worker, slot = assigned["session"], assigned["worker"], assigned["slot"]
    driver = asyncio.create_task(drive(c))
    try:
        first = await wait_frames(r, session, b"-", 12)  # ~0.6 s of video, well inside the 2 s GOP
        assert first[0][1][b"key"] == b"1"
        assert all(f[b"key"] == b"0" for _, f in first[1:])
        # A viewer attaches: the media service asks for a keyframe through the control stream.
        request = {"op": "keyframe", "slot": slot, "session": session}
        r.xadd(POOL.control(worker), request, maxlen=CONTROL_MAXLEN)
        after = await wait_frames(r, session, first[-1][0], 3)
        assert b"1" in [f[b"key"] for _, f in after[:2]], "no keyframe within 2 frames of the request"
        await wait_frames(r, session, after[-1][0], 16)  # 30+ frames in all, however slow the machine
    finally:
        driver.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await driver
    entries = frames(r, session)
    ticks = [int(f[b"tick"]) for _, f in entries]
    t_enc = [float(f[b"t_enc"]) for _, f in entries]
    assert len(entries) >= 30
    assert ticks == list(range(ticks[0], ticks[0] + len(ticks))), "a tick without a frame"
    fps = (len(t_enc) - 1) / ((t_enc[-1] - t_enc[0]) / 1000)
    assert 15 <= fps <= 23, f"{fps:.1f} fps"
    assert all(int(f[b"pts"]) == 4500 * int(f[b"tick"]) for _, f in entries)
    assert max(int(f[b"seq"]) for _, f in entries) >= 1  # frames carry the applied command seq
    assert all(float(f[b"t_enc"]) >= float(f[b"t_applied"]) for _, f in entries)
    dec = av.CodecContext.create("h264", "r")
    pictures = [p for _, f in entries for p in dec.decode(av.Packet(f[b"d"]))]
    assert len(pictures) == len(entries) and (pictures[0].width, pictures[0].height) == (128, 128)
    await c.send({"type": "leave"})
    await c.expect("left")
    await c.close()

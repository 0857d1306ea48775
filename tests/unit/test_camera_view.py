"""Camera switching and tiling (issue 14): the `view` message, its control op, the worker's layout.

From the client's `{"type": "view", "cameras": [...]}` through the gateway's session core (only the
task's own cameras), the control stream entry, the worker's tick core (only for the slot's holder), to
the video pipeline: one camera switches the picture, several are tiled side by side in one H.264
stream whose first frame in the new layout is an IDR of the new size.
"""

from __future__ import annotations

import json

import av
import numpy as np
import pytest
import redis

from gateway.auth import TokenVerifier
from gateway.effects import Control, Send
from gateway.session import Session
from protocol.keys import PoolKeys
from protocol.messages import ProtocolError, View, parse_client_message
from protocol.streams import ControlMessage
from worker.engine import VectorEnv
from worker.tasks import RenderSpec, get_task
from worker.tick import SetView, TickCore
from worker.video import VideoPipeline

SECRET = "unit-test-secret-0123456789abcdef"
T0 = 1_800_000_000_000.0
CATALOG = {"lift": {"name": "lift", "rate_hz": 20, "cameras": ["front", "wrist"]}}


def msg(**fields: object) -> str:
    return json.dumps(fields)


def test_view_message_is_validated() -> None:
    assert parse_client_message(msg(type="view", cameras=["wrist"])) == View(["wrist"])
    assert parse_client_message(msg(type="view", cameras=["front", "wrist"])).cameras == ["front", "wrist"]
    for bad in ([], ["a", "b", "c", "d"], ["front", "front"], ["no,commas"], [""], [3]):
        with pytest.raises(ProtocolError) as err:
            parse_client_message(msg(type="view", cameras=bad))
        assert err.value.code == "invalid_message", bad


def test_control_entry_carries_the_cameras() -> None:
    entry = ControlMessage("view", 2, "s1", cameras="front,wrist")
    fields = {k.encode(): str(v).encode() for k, v in entry.fields().items()}
    assert ControlMessage.from_fields(fields) == entry


def _assigned() -> Session:
    s = Session("sid", TokenVerifier(SECRET, True).verify, lambda: CATALOG)
    s.receive(msg(type="hello"), T0)
    s.receive(msg(type="join", task="lift"), T0)
    s.claimed("assigned", worker="w1", slot=3)
    return s


def _errors(effects: list) -> list[dict]:
    return [e.message for e in effects if isinstance(e, Send) and e.message["type"] == "error"]


def test_session_core_forwards_only_the_tasks_own_cameras() -> None:
    s = _assigned()
    assert s.receive(msg(type="view", cameras=["wrist", "front"]), T0) == [
        Control("view", (("cameras", "wrist,front"),))
    ]
    (err,) = _errors(s.receive(msg(type="view", cameras=["top"]), T0))
    assert err["code"] == "invalid_message" and "front" in err["reason"] and "'top'" in err["reason"]
    waiting = Session("sid2", TokenVerifier(SECRET, True).verify, lambda: CATALOG)
    waiting.receive(msg(type="hello"), T0)
    (err,) = _errors(waiting.receive(msg(type="view", cameras=["front"]), T0))
    assert err["code"] == "not_joined"


def test_tick_core_sets_the_view_only_for_the_slots_holder() -> None:
    from tests.unit.test_tick import Limits, attach, op

    core = TickCore(Limits(), 4, "w1")
    attach(core, 1, "s1")
    assert core.control(op("view", 1, "s1", cameras="front,wrist")) == [SetView(1, "s1", ("front", "wrist"))]
    assert core.control(op("view", 1, "s2", cameras="wrist")) == []  # not the holder
    assert core.control(op("view", 1, "s1")) == []  # no cameras named


@pytest.fixture(scope="module")
def env() -> VectorEnv:
    with VectorEnv(get_task("lift"), 2, threads=1) as e:
        yield e


def _decode(units: list[bytes]) -> list[av.VideoFrame]:
    dec = av.CodecContext.create("h264", "r")
    return [f for u in units for f in dec.decode(av.Packet(u))]


def test_pipeline_switches_and_tiles_the_sessions_cameras(env: VectorEnv, redis_url: str) -> None:
    client = redis.Redis.from_url(redis_url)
    pool = PoolKeys("lift", "view-test")
    video = VideoPipeline(env.model, RenderSpec(), 2)
    try:
        video.publish(client, pool, 1, env.data, [(0, "s1", 1)], 0.0)  # the task's camera: front
        assert video.set_view(0, "s1", ["wrist"])
        video.publish(client, pool, 2, env.data, [(0, "s1", 2)], 0.0)
        assert video.set_view(0, "s1", ["front", "wrist"])
        video.publish(client, pool, 3, env.data, [(0, "s1", 3)], 0.0)
        video.publish(client, pool, 4, env.data, [(0, "s1", 4)], 0.0)
        assert not video.set_view(0, "s1", ["nope"])  # unknown: ignored, the view stays
        video.publish(client, pool, 5, env.data, [(0, "s2", -1)], 0.0)  # a new session: the default again
        assert video.view(0, "s1") == ("front", "wrist") and video.view(0, "s2") == ("front",)
    finally:
        video.close()
    entries = [e[1] for e in client.xrange(pool.frames("s1"))]
    assert [e[b"key"] for e in entries] == [b"1", b"1", b"1", b"0"]  # every new layout starts with an IDR
    frames = [_decode([e[b"d"]])[0].to_ndarray(format="rgb24") for e in entries[:1]]
    wrist = _decode([entries[1][b"d"]])[0].to_ndarray(format="rgb24")
    tiled = _decode([entries[2][b"d"]])[0].to_ndarray(format="rgb24")
    assert frames[0].shape == wrist.shape == (128, 128, 3) and tiled.shape == (128, 256, 3)
    diff = lambda a, b: float(np.abs(a.astype(float) - b.astype(float)).mean())  # noqa: E731
    assert diff(frames[0], wrist) > 10, "the wrist camera shows another picture than the front one"
    assert diff(tiled[:, :128], frames[0]) < 6 and diff(tiled[:, 128:], wrist) < 6, "front | wrist"
    (s2,) = [e[1] for e in client.xrange(pool.frames("s2"))]
    assert _decode([s2[b"d"]])[0].width == 128

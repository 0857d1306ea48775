"""Stream entries of protocol/streams.py: what one service XADDs, another reads back the same."""

from __future__ import annotations

import math

import redis

from protocol.keys import PoolKeys
from protocol.registry import Registry
from protocol.streams import ControlMessage, FrameEntry

POOL = PoolKeys("lift", "streams-test")


def as_read(fields: dict) -> dict[bytes, bytes]:
    """What XREAD gives back for an XADD of these fields."""
    return {k.encode(): v if isinstance(v, bytes) else str(v).encode() for k, v in fields.items()}


def test_control_and_frame_entries_round_trip() -> None:
    end = ControlMessage("end", 3, "s1", operator_success="1")
    assert end.fields() == {"op": "end", "slot": 3, "session": "s1", "operator_success": "1"}
    assert ControlMessage.from_fields(as_read(end.fields())) == end
    frame = FrameEntry(b"\x00\x00\x01", True, 12, 7, 1000.5, 1001.25, 4500)
    assert FrameEntry.from_fields(as_read(frame.fields())) == frame
    assert FrameEntry.from_fields({b"key": b"1"}) is None  # no data: skipped, not fatal
    old = FrameEntry.from_fields({b"d": b"x"})  # an entry without the optional fields
    assert old is not None and old.seq == -1 and math.isnan(old.t_enc)


def test_the_registry_scripts_write_control_entries_of_the_same_shape(redis_url: str) -> None:
    client = redis.Redis.from_url(redis_url)
    registry = Registry(client)
    registry.register(POOL, "w1", 1, 60_000, {})
    assert registry.claim(POOL, "s1", user="ada", device="phone").status == "assigned"
    registry.release(POOL, "s1")
    entries = [ControlMessage.from_fields(f) for _, f in client.xrange(POOL.control("w1"))]
    assert entries == [
        ControlMessage("attach", 0, "s1", user="ada", device="phone"),
        ControlMessage("detach", 0, "s1"),
    ]

"""Redis stream entries between the services: a worker's control stream and a session's frames.

Stream entries are flat field maps (bytes in, bytes out), so each shape here is a typed struct with
`fields()` (what to XADD) and `from_fields()` (what XREAD gave back; None when malformed, so a bad
entry is skipped instead of stopping a reader). The state stream carries one JSON field `m` holding
a `protocol.messages.State` or `EpisodeEnd`. The Lua scripts of protocol/registry.py write `attach`
and `detach` entries with the same field names.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from msgspec import Struct

# estop: robots; view: the session's cameras; pair/unpair: a device of the session starts or stops
# driving `arm` (an episode event)
CONTROL_OPS = frozenset(
    {"attach", "detach", "reset", "discard", "end", "keyframe", "estop", "view", "pair", "unpair"}
)


def _text(value: bytes | str) -> str:
    return value.decode() if isinstance(value, bytes) else value


def _get(fields: Mapping[Any, Any], name: str, default: str = "") -> str:
    raw = fields.get(name.encode(), fields.get(name, default))
    return _text(raw)


class ControlMessage(Struct, frozen=True):
    """One entry of a worker's control stream.

    attach/detach: the registry (a claim or a release); reset/discard/end: the gateway for its session
    (`operator_success` "1"/"0": the operator's own verdict on an `end`); keyframe: the media
    service (`why`, for the logs); view: the gateway for its session (`cameras`: the camera names the
    video shows, comma-separated, side by side in this order); pair/unpair: the gateway, when a paired
    device starts or stops driving `arm` of the session (recorded as episode events; `device`, `user`
    of that device).
    """

    op: str
    slot: int
    session: str
    user: str = ""
    device: str = ""
    operator_success: str = ""
    why: str = ""
    cameras: str = ""
    arm: str = ""

    def fields(self) -> dict[str, str | int]:
        out: dict[str, str | int] = {"op": self.op, "slot": self.slot, "session": self.session}
        for name in ("user", "device", "operator_success", "why", "cameras", "arm"):
            value = getattr(self, name)
            if value:
                out[name] = value
        return out

    @classmethod
    def from_fields(cls, fields: Mapping[Any, Any]) -> ControlMessage | None:
        try:
            slot = int(_get(fields, "slot", "-1"))
        except ValueError:
            return None
        op = _get(fields, "op")
        if op not in CONTROL_OPS:
            return None
        return cls(
            op,
            slot,
            _get(fields, "session"),
            _get(fields, "user"),
            _get(fields, "device"),
            _get(fields, "operator_success"),
            _get(fields, "why"),
            _get(fields, "cameras"),
            _get(fields, "arm"),
        )


class FrameEntry(Struct, frozen=True):
    """One encoded video frame of one session, as the worker appends it to the frames stream."""

    data: bytes  # H.264 access unit (Annex B)
    keyframe: bool
    tick: int  # the worker tick it shows
    seq: int  # the last command applied at that tick (-1: none)
    t_applied: float  # ms: when that tick's targets were applied
    t_enc: float  # ms: when the frame was encoded
    pts: int  # 90 kHz

    def fields(self) -> dict[str, bytes | int | float]:
        return {
            "d": self.data,
            "key": b"1" if self.keyframe else b"0",
            "tick": self.tick,
            "seq": self.seq,
            "t_applied": self.t_applied,
            "t_enc": self.t_enc,
            "pts": self.pts,
        }

    @classmethod
    def from_fields(cls, fields: Mapping[bytes, bytes]) -> FrameEntry | None:
        try:
            return cls(
                fields[b"d"],
                fields.get(b"key") == b"1",
                int(fields.get(b"tick", b"0")),
                int(fields.get(b"seq", b"-1")),
                float(fields.get(b"t_applied", b"nan")),
                float(fields.get(b"t_enc", b"nan")),
                int(fields.get(b"pts", b"0")),
            )
        except (KeyError, ValueError):
            return None

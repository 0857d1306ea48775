"""What one synthetic client measures, fed by the client shell: pure (times are passed in, in ms).

- client→gateway latency: `t_recv − t_sent` of each newly applied command (the published "avg
  latency"; one clock, so no offset), counted once per seq;
- end to end: receive time of the first state with `seq ≥ s`, minus `t_sent(s)`, for every sent s
  (a command superseded before a tick applied it is served by the newer one: latest-value control);
- frame: `t_enc` of the first frame with `seq ≥ s` minus `t_sent(s)` (encode done; WebRTC transport
  and decode are not in it);
- dropped: state `step` gaps (stats.GapCounter);
- episodes that succeeded, as the operator sees it: those with a state whose `success` is set
  (`episode_end`, which also says so, comes only from a worker that records).

Samples before `window_ms` (warm-up) are not kept; message counts are always kept.
"""

from __future__ import annotations

from collections import Counter, OrderedDict
from dataclasses import dataclass, field
from typing import Any

from loadtest.stats import GapCounter

PENDING_MAX = 400  # seqs awaiting a state (20 s at 20 Hz); older ones are abandoned, never leaked


@dataclass
class Meter:
    window_ms: float = 0.0
    sent: Counter[str] = field(default_factory=Counter)
    received: Counter[str] = field(default_factory=Counter)
    bytes_sent: int = 0
    bytes_received: int = 0
    c2g_ms: list[float] = field(default_factory=list)
    e2e_ms: list[float] = field(default_factory=list)
    frame_ms: list[float] = field(default_factory=list)
    assign_ms: list[float] = field(default_factory=list)  # join → assigned, queue wait included
    queue_wait_ms: list[float] = field(default_factory=list)  # first queued → assigned (queued joins)
    errors: Counter[str] = field(default_factory=Counter)
    episodes: int = 0
    successes: int = 0  # episode_end messages that say success
    succeeded: int = 0  # episodes with a successful state
    frames: int = 0
    _pending: OrderedDict[int, float] = field(default_factory=OrderedDict)
    _frame_pending: OrderedDict[int, float] = field(default_factory=OrderedDict)
    _last_seq: int = -1
    _succeeded_episode: int | None = None  # the episode last counted in `succeeded`
    _gaps: GapCounter = field(default_factory=GapCounter)

    @property
    def dropped(self) -> int:
        return self._gaps.dropped

    def on_send(self, kind: str, nbytes: int, seq: int | None = None, t_ms: float | None = None) -> None:
        self.sent[kind] += 1
        self.bytes_sent += nbytes
        if seq is not None and t_ms is not None:
            for pending in (self._pending, self._frame_pending):
                pending[seq] = t_ms
                while len(pending) > PENDING_MAX:
                    pending.popitem(last=False)

    def on_message(self, msg: dict[str, Any], nbytes: int, now_ms: float) -> None:
        kind = str(msg.get("type", "?"))
        self.received[kind] += 1
        self.bytes_received += nbytes
        if kind == "state":
            self._on_state(msg, now_ms)
        elif kind == "error":
            self.errors[str(msg.get("code", "?"))] += 1
        elif kind == "episode_end":
            self.episodes += 1
            self.successes += bool(msg.get("success"))

    def _on_state(self, msg: dict[str, Any], now_ms: float) -> None:
        episode = int(msg.get("episode", 0))
        self._gaps.feed(episode, int(msg.get("step", 0)))
        if msg.get("success") and episode != self._succeeded_episode:
            self._succeeded_episode = episode
            self.succeeded += 1
        seq = int(msg.get("seq", -1))
        keep = now_ms >= self.window_ms
        if seq > self._last_seq and seq >= 0:
            self._last_seq = seq
            if keep and msg.get("t_recv") is not None and msg.get("t_sent") is not None:
                self.c2g_ms.append(float(msg["t_recv"]) - float(msg["t_sent"]))
        while self._pending:
            first = next(iter(self._pending))
            if first > seq:
                break
            t_sent = self._pending.pop(first)
            if keep:
                self.e2e_ms.append(now_ms - t_sent)

    def on_frame(self, seq: int, t_enc_ms: float) -> None:
        self.frames += 1
        while self._frame_pending:
            first = next(iter(self._frame_pending))
            if first > seq:
                break
            t_sent = self._frame_pending.pop(first)
            if t_enc_ms >= self.window_ms:
                self.frame_ms.append(t_enc_ms - t_sent)

    def on_assigned(self, joined_ms: float, queued_ms: float | None, now_ms: float) -> None:
        """Assignment time is kept even in warm-up: joins mostly happen then."""
        self.assign_ms.append(now_ms - joined_ms)
        if queued_ms is not None:
            self.queue_wait_ms.append(now_ms - queued_ms)

    def forget_pending(self) -> None:
        """After a leave: commands of the old session will never be applied."""
        self._pending.clear()
        self._frame_pending.clear()
        self._last_seq = -1
        self._succeeded_episode = None  # the next session numbers its episodes afresh
        self._gaps.episode = None  # the next session's steps start afresh; drops so far are kept

    def as_dict(self) -> dict[str, Any]:
        return {
            "sent": dict(self.sent),
            "received": dict(self.received),
            "bytes_sent": self.bytes_sent,
            "bytes_received": self.bytes_received,
            "dropped": self.dropped,
            "c2g_ms": self.c2g_ms,
            "e2e_ms": self.e2e_ms,
            "frame_ms": self.frame_ms,
            "assign_ms": self.assign_ms,
            "queue_wait_ms": self.queue_wait_ms,
            "errors": dict(self.errors),
            "episodes": self.episodes,
            "successes": self.successes,
            "succeeded": self.succeeded,
            "frames": self.frames,
        }

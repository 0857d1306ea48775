"""meter: what one client measures, from scripted sends and states (times in ms, passed in)."""

from __future__ import annotations

import pytest

from loadtest.meter import PENDING_MAX, Meter


def state(seq: int, step: int, t_sent: float, t_recv: float, episode: int = 0) -> dict:
    return {"type": "state", "seq": seq, "step": step, "episode": episode, "t_sent": t_sent, "t_recv": t_recv}


def test_latencies_from_states() -> None:
    m = Meter()
    m.on_send("cmd", 100, seq=1, t_ms=1000.0)
    m.on_send("cmd", 100, seq=2, t_ms=1050.0)
    m.on_message(state(-1, 1, 0, 0), 80, 1010.0)  # nothing applied yet: no sample
    assert m.e2e_ms == [] and m.c2g_ms == []
    m.on_message(state(2, 2, 1050.0, 1051.0), 80, 1090.0)  # seq 1 was superseded: served by seq 2
    assert m.e2e_ms == [90.0, 40.0]
    assert m.c2g_ms == [1.0]
    m.on_message(state(2, 3, 1050.0, 1051.0), 80, 1140.0)  # same seq again: counted once
    assert m.c2g_ms == [1.0] and len(m.e2e_ms) == 2
    assert m.sent["cmd"] == 2 and m.received["state"] == 3 and m.bytes_received == 240


def test_drops_are_step_gaps() -> None:
    m = Meter()
    for step in (1, 2, 5):
        m.on_message(state(-1, step, 0, 0), 10, 0.0)
    assert m.dropped == 2


def test_warm_up_samples_dropped_but_counts_kept() -> None:
    m = Meter(window_ms=2000.0)
    m.on_send("cmd", 10, seq=1, t_ms=1000.0)
    m.on_message(state(1, 1, 1000.0, 1001.0), 10, 1040.0)
    assert m.e2e_ms == [] and m.c2g_ms == [] and m.received["state"] == 1


def test_frames() -> None:
    m = Meter()
    m.on_send("cmd", 10, seq=1, t_ms=1000.0)
    m.on_send("cmd", 10, seq=2, t_ms=1050.0)
    m.on_frame(1, 1070.0)
    m.on_frame(2, 1120.0)
    m.on_frame(2, 1170.0)  # a later frame of the same seq is not a new sample
    assert m.frame_ms == [70.0, 70.0] and m.frames == 3


def test_assignment_and_queue_wait() -> None:
    m = Meter()
    m.on_assigned(joined_ms=100.0, queued_ms=None, now_ms=105.0)
    m.on_assigned(joined_ms=100.0, queued_ms=101.0, now_ms=600.0)
    assert m.assign_ms == [5.0, 500.0] and m.queue_wait_ms == [499.0]


def test_errors_and_episodes() -> None:
    m = Meter()
    m.on_message({"type": "error", "code": "rate_limited"}, 10, 0.0)
    m.on_message({"type": "episode_end", "success": True}, 10, 0.0)
    m.on_message({"type": "episode_end", "success": False}, 10, 0.0)
    assert m.errors == {"rate_limited": 1} and m.episodes == 2 and m.successes == 1


def test_pending_is_bounded_and_forgotten_on_leave() -> None:
    m = Meter()
    for s in range(PENDING_MAX + 50):
        m.on_send("cmd", 1, seq=s, t_ms=float(s))
    assert len(m._pending) == PENDING_MAX
    m.on_message(state(-1, 1, 0, 0), 1, 0.0)
    m.on_message(state(-1, 3, 0, 0), 1, 0.0)
    m.forget_pending()
    assert not m._pending and m.dropped == 1
    m.on_message(state(-1, 1, 0, 0), 1, 0.0)  # a new session starts at step 1: no drop
    assert m.dropped == 1


def test_as_dict_is_complete() -> None:
    d = Meter().as_dict()
    assert set(d) >= {"sent", "received", "dropped", "c2g_ms", "e2e_ms", "frame_ms", "assign_ms", "errors"}
    assert d["dropped"] == 0
    assert pytest.approx(0) == d["bytes_sent"]


def test_successful_episodes_are_counted_once_from_states() -> None:
    m = Meter()
    for episode, step, success in [(0, 1, False), (0, 2, True), (0, 3, True), (1, 1, False), (2, 1, True)]:
        state = {"type": "state", "episode": episode, "step": step, "seq": -1, "success": success}
        m.on_message(state, 10, 0.0)
    assert m.succeeded == 2 and m.successes == 0  # no episode_end: a worker that does not record
    m.forget_pending()  # a new session numbers its episodes from 0 again
    m.on_message({"type": "state", "episode": 2, "step": 1, "seq": -1, "success": True}, 10, 0.0)
    assert m.succeeded == 3

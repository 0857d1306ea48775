"""Property-based fuzzing of the session core: 10,000 generated messages (valid, malformed, hostile),
each invalid one answered with its typed error, nothing crashes or closes, and the session keeps
driving after every one of them."""

from __future__ import annotations

import json

from hypothesis import HealthCheck, given, settings

from gateway.auth import TokenVerifier
from gateway.session import Close, Phase, Send, Session, StoreCommand
from tests.fuzz.strategies import Tagged, any_message

T0 = 1_800_000_000_000.0
PROBE = json.dumps(
    {"type": "cmd", "seq": 10**7, "t": 1, "mode": "twist", "twist": {"v": [0, 0, 0.01], "w": [0, 0, 0]}}
)


def assigned_session() -> Session:
    s = Session("sid", TokenVerifier("", open_mode=True).verify, lambda: {"lift": {}})
    s.receive('{"type": "hello"}', T0)
    s.receive('{"type": "join", "task": "lift"}', T0)
    s.claimed("assigned", worker="w", slot=0)
    return s


SESSION = assigned_session()


@settings(max_examples=10_000, deadline=None, suppress_health_check=list(HealthCheck), database=None)
@given(any_message)
def test_every_message_gets_the_right_answer_and_the_session_survives(message: Tagged) -> None:
    raw, expected = message
    s = assigned_session()
    effects = s.receive(raw, T0 + 30.0)
    errors = [e.message["code"] for e in effects if isinstance(e, Send) and e.message["type"] == "error"]
    assert not any(isinstance(e, Close) for e in effects), raw[:200]
    if expected:
        assert len(errors) == 1 and errors[0] in expected, (raw[:200], errors, expected)
    else:
        assert errors == [], (raw[:200], errors)
    assert s.phase is Phase.ASSIGNED
    probe = s.receive(PROBE, T0 + 60.0)
    assert isinstance(probe[0], StoreCommand) and probe[0].command.seq == 10**7
    # One long-lived session takes every message too: state accumulated across them must not break it.
    SESSION.receive(raw, T0)

"""Property-based fuzzing of the session core: 10,000 generated messages (valid, malformed, hostile),
each invalid one answered with its typed error, nothing crashes or closes, and the session keeps
driving after every one of them."""

from __future__ import annotations

import json
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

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


# ---------------------------------------------------------------- a paired device of a two-arm task
TWO_ARMS = {"two_arm_lift": {"arms": ["right", "left"]}}


def paired_session() -> Session:
    """A second device of the same (open-mode) user, paired as "left" (Redis answers fed in)."""
    s = Session("conn2", TokenVerifier("", open_mode=True).verify, lambda: TWO_ARMS)
    s.receive('{"type": "hello"}', T0)
    s.receive('{"type": "pair_join", "code": "ABCD2345"}', T0)
    rec = {
        "user": s.identity.user if s.identity else "",
        "session": "sid",
        "task": "two_arm_lift",
        "region": "local",
        "arm": "left",
    }
    s.pair_code_consumed("ok", rec)
    s.arm_joined("ok", "w:0")
    return s


_any_arm = st.one_of(
    st.sampled_from(["right", "left", "main"]), st.from_regex(r"\A[a-z0-9][a-z0-9_-]{0,31}\Z")
)
_arm_message = st.builds(
    lambda kind, arm, seq: (
        kind,
        arm,
        json.dumps(
            {"type": "gripper", "closed": True, "arm": arm}
            if kind == "gripper"
            else {
                "type": "cmd",
                "seq": seq,
                "t": 1,
                "mode": "twist",
                "twist": {"v": [0, 0, 0], "w": [0, 0, 0]},
                "arm": arm,
            }
        ),
    ),
    st.sampled_from(["cmd", "gripper"]),
    _any_arm,
    st.integers(0, 10**6),
)


@settings(max_examples=2_000, deadline=None, suppress_health_check=list(HealthCheck), database=None)
@given(st.one_of(any_message, _arm_message))
def test_a_paired_device_drives_only_its_own_arm_whatever_it_is_sent(message: Any) -> None:
    s = paired_session()
    raw = message[0] if len(message) == 2 else message[2]
    effects = s.receive(raw, T0 + 30.0)
    errors = [e.message["code"] for e in effects if isinstance(e, Send) and e.message["type"] == "error"]
    assert not any(isinstance(e, Close) for e in effects)
    if len(message) == 3:  # an arm message: only "left" is stored, "right" is another device's
        _, arm, _ = message
        expected = [] if arm == "left" else ["not_your_arm"] if arm == "right" else ["unknown_arm"]
        assert errors == expected, (message, errors)
    assert all(e.arm == "left" for e in effects if isinstance(e, StoreCommand))
    assert s.phase is Phase.ASSIGNED and s.id == "sid"
    probe = s.receive(PROBE, T0 + 60.0)
    assert isinstance(probe[0], StoreCommand) and probe[0].arm == "left"

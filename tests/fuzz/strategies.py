"""Hypothesis strategies for client messages: valid, malformed and hostile, each with the error
codes a correct gateway may answer (an empty set: no error at all)."""

from __future__ import annotations

import json
import math

from hypothesis import strategies as st

from protocol.messages import CLIENT_TYPES, MAX_MESSAGE_BYTES, valid_name

NO_ERROR: frozenset[str] = frozenset()
Tagged = tuple[str, frozenset[str]]

finite = st.floats(min_value=-0.5, max_value=0.5, allow_nan=False)
unit_quat = (
    st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4)
    .filter(lambda q: sum(c * c for c in q) > 0.01)
    .map(lambda q: [c / math.sqrt(sum(x * x for x in q)) for c in q])
)
seq = st.integers(min_value=0, max_value=10**6)


def _dump(obj: object) -> str:
    return json.dumps(obj)


valid_pose = st.builds(
    lambda s, p, q, e: _dump(
        {"type": "cmd", "seq": s, "t": 1.7e12, "mode": "pose", "pose": {"p": p, "q": q}, "engaged": e}
    ),
    seq,
    st.lists(finite, min_size=3, max_size=3),
    unit_quat,
    st.booleans(),
)
valid_twist = st.builds(
    lambda s, v, w: _dump({"type": "cmd", "seq": s, "t": 1.7e12, "mode": "twist", "twist": {"v": v, "w": w}}),
    seq,
    st.lists(finite, min_size=3, max_size=3),
    st.lists(finite, min_size=3, max_size=3),
)
valid_other = st.sampled_from(
    [
        '{"type": "gripper", "closed": true}',
        '{"type": "gripper", "closed": false}',
        '{"type": "ping", "t": 1}',
        '{"type": "reset"}',
        '{"type": "discard"}',
        '{"type": "end"}',
        '{"type": "end", "success": true}',
        '{"type": "estop"}',
    ]
)
valid = st.one_of(valid_pose, valid_twist, valid_other).map(lambda raw: (raw, NO_ERROR))


def _not_json(raw: str) -> bool:
    try:
        json.loads(raw)
    except ValueError:
        return True
    return False


bad_json = st.one_of(
    st.text(max_size=200).map(lambda t: "{" + t).filter(_not_json),  # "{" + "}" is JSON: unknown_type
    st.sampled_from(["", "{", "}", "{'type': 'cmd'}", '{"type": "cmd",}', "nul", "\x00\x01", "[1,"]),
    st.sampled_from(["NaN", "Infinity", "-Infinity", "1e400", "-1e999"]).map(
        lambda lit: (
            '{"type": "cmd", "seq": 1, "t": 1, "mode": "pose", "pose": {"p": [' + lit + ", 0, 0], "
            '"q": [1, 0, 0, 0]}}'
        )
    ),
).map(lambda raw: (raw, frozenset({"bad_json"})))

not_object = st.one_of(st.integers(), st.text(max_size=50), st.lists(st.integers(), max_size=5)).map(
    lambda v: (_dump(v), frozenset({"invalid_message"}))
)
unknown_type = st.one_of(
    st.text(max_size=30).filter(lambda t: t not in CLIENT_TYPES).map(lambda t: {"type": t}),
    st.just({"seq": 1}),
    st.integers().map(lambda i: {"type": i}),
).map(lambda obj: (_dump(obj), frozenset({"unknown_type"})))

_bad_values = st.one_of(
    st.floats(min_value=10.5, max_value=1e300),
    st.floats(min_value=-1e300, max_value=-10.5),
    st.text(max_size=5),
    st.none(),
    st.booleans().map(lambda b: [b]),
)
invalid_fields = st.one_of(
    st.builds(
        lambda s, x: _dump(
            {"type": "cmd", "seq": s, "t": 1, "mode": "pose", "pose": {"p": [x, 0, 0], "q": [1, 0, 0, 0]}}
        ),
        seq,
        _bad_values,
    ),
    st.builds(
        lambda s, n: _dump(
            {"type": "cmd", "seq": s, "t": 1, "mode": "pose", "pose": {"p": [0] * n, "q": [1, 0, 0, 0]}}
        ),
        seq,
        st.integers(0, 8).filter(lambda n: n != 3),
    ),
    st.builds(
        lambda s, w: _dump(
            {"type": "cmd", "seq": s, "t": 1, "mode": "pose", "pose": {"p": [0, 0, 0], "q": [w, 0, 0, 0]}}
        ),
        seq,
        st.floats(0, 0.9, allow_nan=False),
    ),
    st.builds(
        lambda s: _dump(
            {"type": "cmd", "seq": -s - 1, "t": 1, "mode": "twist", "twist": {"v": [0, 0, 0], "w": [0, 0, 0]}}
        ),
        seq,
    ),
    st.builds(lambda m: _dump({"type": "cmd", "seq": 1, "t": 1, "mode": m}), st.text(max_size=10)),
    st.builds(
        lambda v: _dump(
            {"type": "cmd", "seq": 1, "t": 1, "mode": "twist", "twist": {"v": [v, 0, 0], "w": [0, 0, 0]}}
        ),
        _bad_values,
    ),
    st.builds(
        lambda c: _dump({"type": "gripper", "closed": c}), st.one_of(st.text(max_size=4), st.integers())
    ),
    st.builds(
        lambda d: _dump({"type": "join", "task": "lift", "device": d}),
        st.text(max_size=10).filter(
            lambda d: d not in {"keyboard", "gamepad", "spacemouse", "phone", "vr", "script", "policy"}
        ),
    ),
    st.builds(
        lambda t: _dump({"type": "join", "task": t}),
        st.text(min_size=1, max_size=40).filter(lambda t: not valid_name(t)),
    ),
).map(lambda raw: (raw, frozenset({"invalid_message"})))

hostile = st.one_of(
    st.integers(MAX_MESSAGE_BYTES + 1, MAX_MESSAGE_BYTES * 3).map(
        lambda n: (_dump({"type": "ping", "t": 1, "pad": "x" * n}), frozenset({"too_large"}))
    ),
    st.integers(500, 2000).map(lambda d: ("[" * d + "]" * d, frozenset({"bad_json", "invalid_message"}))),
    st.just(('{"type": "join", "task": "lift"}', frozenset({"already_joined"}))),
    st.just(('{"type": "hello"}', frozenset({"invalid_message"}))),
    st.just(('{"type": "join", "task": "no-such-task"}', frozenset({"already_joined", "unknown_task"}))),
    st.builds(
        lambda t: (
            _dump(
                {
                    "type": "cmd",
                    "session": "someone-else",
                    "seq": 1,
                    "t": t,
                    "mode": "twist",
                    "twist": {"v": [0, 0, 0], "w": [0, 0, 0]},
                }
            ),
            NO_ERROR,
        ),
        st.floats(0, 1e12),
    ),
)

# Pairing and arms, on the fuzz session's single-arm task (its one arm is "main").
arm_name = st.from_regex(r"\A[a-z0-9][a-z0-9_-]{0,31}\Z").filter(lambda a: a != "main")
arms = st.one_of(
    st.just(('{"type": "pair_request", "arm": "main"}', NO_ERROR)),
    arm_name.map(lambda a: (_dump({"type": "pair_request", "arm": a}), frozenset({"unknown_arm"}))),
    arm_name.map(
        lambda a: (
            _dump(
                {
                    "type": "cmd",
                    "seq": 1,
                    "t": 1,
                    "mode": "twist",
                    "twist": {"v": [0, 0, 0], "w": [0, 0, 0]},
                    "arm": a,
                }
            ),
            frozenset({"unknown_arm"}),
        )
    ),
    arm_name.map(
        lambda a: (_dump({"type": "gripper", "closed": True, "arm": a}), frozenset({"unknown_arm"}))
    ),
    st.just(('{"type": "gripper", "closed": true, "arm": "main"}', NO_ERROR)),
    st.text(max_size=40)
    .filter(lambda a: not valid_name(a))
    .map(lambda a: (_dump({"type": "gripper", "closed": True, "arm": a}), frozenset({"invalid_message"}))),
    st.from_regex(r"\A[0-9A-Za-z]{4,16}\Z").map(
        lambda c: (_dump({"type": "pair_join", "code": c}), frozenset({"already_joined"}))
    ),
    st.text(max_size=20)
    .filter(lambda c: not c.isalnum() or not 4 <= len(c) <= 16 or not c.isascii())
    .map(lambda c: (_dump({"type": "pair_join", "code": c}), frozenset({"invalid_message"}))),
)

any_message = st.one_of(valid, bad_json, not_object, unknown_type, invalid_fields, hostile, arms)

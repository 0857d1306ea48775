"""Client message validation: every bad input gets its typed error and a readable reason."""

from __future__ import annotations

import json

import msgspec
import pytest
from hypothesis import given, settings

from protocol.messages import (
    CLIENT_TYPES,
    MAX_MESSAGE_BYTES,
    Cmd,
    ErrorCode,
    Join,
    Ping,
    ProtocolError,
    parse_client_message,
)
from tests.fuzz.strategies import any_message


def cmd(**over: object) -> str:
    msg = {
        "type": "cmd",
        "seq": 1,
        "t": 1.7e12,
        "mode": "pose",
        "pose": {"p": [0.1, 0.2, 0.3], "q": [1, 0, 0, 0]},
        "engaged": True,
    }
    msg.update(over)
    return json.dumps(msg)


def code_of(raw: str | bytes) -> str:
    with pytest.raises(ProtocolError) as info:
        parse_client_message(raw)
    assert info.value.reason
    return info.value.code


def test_valid_messages_parse() -> None:
    assert isinstance(parse_client_message(cmd()), Cmd)
    join = parse_client_message('{"type":"join","task":"lift"}')
    assert isinstance(join, Join) and (join.region, join.device) == ("local", "keyboard")
    twist = parse_client_message(cmd(mode="twist", pose=None, twist={"v": [0, 0, 0.1], "w": [0, 0, 0]}))
    assert isinstance(twist, Cmd) and twist.twist is not None


@pytest.mark.parametrize(
    ("raw", "code"),
    [
        ("{not json", ErrorCode.BAD_JSON),
        ("[1, 2]", ErrorCode.INVALID),
        ('{"type": "dance"}', ErrorCode.UNKNOWN_TYPE),
        ('{"seq": 1}', ErrorCode.UNKNOWN_TYPE),
        ('{"type": "join"}', ErrorCode.INVALID),
        ('{"type": "join", "task": "Lift{x}"}', ErrorCode.INVALID),
        ('{"type": "join", "task": "lift", "device": "toaster"}', ErrorCode.INVALID),
        (cmd(seq=-1), ErrorCode.INVALID),
        (cmd(mode="fly"), ErrorCode.INVALID),
        (cmd(pose=None), ErrorCode.INVALID),
        (cmd(mode="twist", pose=None), ErrorCode.INVALID),
        (cmd(pose={"p": [0, 0], "q": [1, 0, 0, 0]}), ErrorCode.INVALID),
        (cmd(pose={"p": [1e308, 0, 0], "q": [1, 0, 0, 0]}), ErrorCode.INVALID),
        (cmd(pose={"p": [0, 0, 0], "q": [0.5, 0, 0, 0]}), ErrorCode.INVALID),
        (cmd(pose={"p": ["a", 0, 0], "q": [1, 0, 0, 0]}), ErrorCode.INVALID),
        (cmd(twist={"v": [99, 0, 0], "w": [0, 0, 0]}, mode="twist"), ErrorCode.INVALID),
        ("x" * (MAX_MESSAGE_BYTES + 1), ErrorCode.TOO_LARGE),
    ],
)
def test_bad_messages_get_typed_errors(raw: str, code: str) -> None:
    assert code_of(raw) == code


def test_the_size_limit_counts_bytes_not_characters() -> None:
    """A text frame of multi-byte characters under the limit in characters is over it in bytes."""
    pad = "\u20ac" * (MAX_MESSAGE_BYTES // 3 + 10)  # the euro sign: 3 bytes in UTF-8
    raw = json.dumps({"type": "ping", "t": 1.0, "pad": pad}, ensure_ascii=False)
    assert len(raw) <= MAX_MESSAGE_BYTES < len(raw.encode())
    assert code_of(raw) == code_of(raw.encode()) == ErrorCode.TOO_LARGE
    fits = json.dumps({"type": "ping", "t": 1.0, "pad": pad[: MAX_MESSAGE_BYTES // 4]}, ensure_ascii=False)
    assert isinstance(parse_client_message(fits), Ping)


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity", "1e400"])
def test_nan_and_inf_poses_are_refused(literal: str) -> None:
    raw = cmd().replace("0.1, 0.2", f"{literal}, 0.2")
    assert code_of(raw) in (ErrorCode.INVALID, ErrorCode.BAD_JSON)


def test_fatal_flag_only_for_auth_errors() -> None:
    assert ProtocolError(ErrorCode.AUTH_INVALID, "x").fatal
    assert not ProtocolError(ErrorCode.INVALID, "x").fatal


def _two_step(raw: str | bytes) -> object:
    """The reference reading: JSON to builtins, then the struct its last `type` names."""
    obj = msgspec.json.decode(raw)
    return msgspec.convert(obj, CLIENT_TYPES[obj["type"]])


def test_a_repeated_type_key_is_read_as_before_the_last_one_wins() -> None:
    """The one-pass typed decode refuses a repeated tag; the two-step path then reads it as ever."""
    raw = '{"type":"cmd","type":"ping","t":1}'
    assert parse_client_message(raw) == Ping(1.0) == _two_step(raw)
    twist = (
        '{"type":"ping","t":1,"type":"cmd","seq":2,"t":3,'
        '"mode":"twist","twist":{"v":[0,0,0],"w":[1,0,0]}}'
    )
    assert parse_client_message(twist) == _two_step(twist)


@settings(max_examples=300, deadline=None)
@given(any_message)
def test_the_fast_path_accepts_exactly_what_the_two_step_reading_accepts(case: tuple[str, str]) -> None:
    raw, _ = case
    try:
        expected: object = _two_step(raw)
    except Exception:
        expected = None
    try:
        got: object = parse_client_message(raw)
    except ProtocolError:
        got = None
    if expected is not None and got is None:  # refused by what a schema cannot state: size, q, mode
        with pytest.raises(ProtocolError, match=r"unit quaternion|needs a|exceeds"):
            parse_client_message(raw)
    else:
        assert got == expected

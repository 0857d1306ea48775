"""Bad input through the real gateway: typed errors, and the session keeps working (auth aside)."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator

import pytest
import websockets

from gateway.auth import create_token
from protocol.local import free_port
from tests.conftest import RedisServer
from tests.integration.conftest import SECRET, Client, Platform, make_platform


@pytest.fixture(scope="module")
def secured(redis_server: RedisServer) -> Iterator[tuple[Platform, int]]:
    """One 4-slot worker with an open gateway and a token-checking gateway beside it."""
    plat = make_platform(redis_server)
    plat.start_worker("w", 4)
    plat.wait_workers(1)
    plat.start_gateway()
    secure_port = plat.start_gateway("secure", port=free_port(), open_mode=False)
    yield plat, secure_port
    plat.stop()


BAD = [
    ("{oops", "bad_json"),
    ('{"type": "teleport"}', "unknown_type"),
    (
        '{"type": "cmd", "seq": 9, "t": 1, "mode": "pose", "pose": {"p": [NaN, 0, 0], "q": [1,0,0,0]}}',
        "bad_json",
    ),
    (
        '{"type": "cmd", "seq": 9, "t": 1, "mode": "pose", "pose": {"p": [1e999, 0, 0], "q": [1,0,0,0]}}',
        "bad_json",
    ),
    (
        '{"type": "cmd", "seq": 9, "t": 1, "mode": "pose", "pose": {"p": [5e6, 0, 0], "q": [1,0,0,0]}}',
        "invalid_message",
    ),
    (
        '{"type": "cmd", "seq": 9, "t": 1, "mode": "twist", "twist": {"v": [0, 0], "w": [0, 0, 0]}}',
        "invalid_message",
    ),
    (
        '{"type": "cmd", "seq": 9, "t": 1, "mode": "twist", "twist": {"v": [Infinity, 0, 0], "w": [0,0,0]}}',
        "bad_json",  # NaN and Infinity are not JSON literals (docs/protocol.md, error codes)
    ),
    ('[{"type": "ping", "t": 1}]', "invalid_message"),  # not an object, so no `type` to look at
    ('{"t": 1}', "unknown_type"),  # an object without `type`
    (json.dumps({"type": "ping", "t": 1, "pad": "x" * 5000}), "too_large"),
    ('{"type": "join", "task": "lift"}', "already_joined"),
]


async def test_each_bad_message_gets_its_error_and_the_session_keeps_driving(
    secured: tuple[Platform, int],
) -> None:
    plat, _ = secured
    c = await Client.connect(plat.ws_url)
    await c.hello()
    assert (await c.join())["type"] == "assigned"
    for raw, code in BAD:
        await c.send(raw)
        err = await c.expect("error")
        assert (err["code"], err["fatal"]) == (code, False), raw
        assert err["reason"]
        await c.pose([0.0, 0.0, 0.01])
        assert (await c.state_after(c.seq))["seq"] == c.seq  # still assigned and driving
    await c.close()


async def test_unknown_task_is_refused_and_a_known_one_still_joins(secured: tuple[Platform, int]) -> None:
    plat, _ = secured
    c = await Client.connect(plat.ws_url)
    await c.hello()
    err = await c.join(task="juggling")
    assert (err["type"], err["code"]) == ("error", "unknown_task") and "lift" in err["reason"]
    assert (await c.join())["type"] == "assigned"
    await c.close()


async def test_oversized_frame_closes_only_that_connection(secured: tuple[Platform, int]) -> None:
    plat, _ = secured
    c = await Client.connect(plat.ws_url)
    await c.hello()
    await c.send("x" * (300 * 1024))
    with pytest.raises(websockets.ConnectionClosed) as info:
        await c.expect("pong")
    assert info.value.rcvd is not None and info.value.rcvd.code == 1009
    other = await Client.connect(plat.ws_url)
    await other.hello()
    await other.send({"type": "ping", "t": 1})
    assert (await other.expect("pong"))["t"] == 1
    await other.close()


@pytest.mark.parametrize(
    ("token", "code"),
    [
        (None, "not_authenticated"),
        ("eyJhbGciOiJIUzI1NiJ9.e30.forged", "auth_invalid"),
        (
            create_token("another-key-0123456789abcdef0123456789", "eve", ["*"], 3600, time.time()),
            "auth_invalid",
        ),
        (create_token(SECRET, "ada", ["*"], 60, time.time() - 3600), "auth_expired"),
    ],
)
async def test_bad_tokens_are_refused_and_closed(
    secured: tuple[Platform, int], token: str | None, code: str
) -> None:
    _, port = secured
    c = await Client.connect(f"ws://127.0.0.1:{port}/ws")
    await c.send({"type": "hello", "token": token} if token else {"type": "hello"})
    err = await c.expect("error")
    assert (err["code"], err["fatal"]) == (code, True)
    with pytest.raises(websockets.ConnectionClosed) as info:
        await c.expect("welcome")
    assert info.value.rcvd is not None and info.value.rcvd.code == 4001


async def test_valid_token_drives_only_its_tasks(secured: tuple[Platform, int]) -> None:
    _, port = secured
    c = await Client.connect(f"ws://127.0.0.1:{port}/ws")
    welcome = await c.hello(create_token(SECRET, "ada", ["lift"], 3600, time.time()))
    assert welcome["user"] == "ada" and welcome["tasks"] == ["lift"]
    assert (await c.join())["type"] == "assigned"
    await c.close()
    d = await Client.connect(f"ws://127.0.0.1:{port}/ws")
    await d.hello(create_token(SECRET, "bo", ["stack"], 3600, time.time()))
    err = await d.join()
    assert (err["type"], err["code"]) == ("error", "forbidden_task")
    await d.close()


@pytest.mark.parametrize("claims", [{}, {"tasks": []}], ids=["tasks-missing", "tasks-empty"])
async def test_a_token_naming_no_task_drives_none(secured: tuple[Platform, int], claims: dict) -> None:
    """The first-hour security hole: a token without `tasks` used to drive every task."""
    import jwt

    _, port = secured
    now = int(time.time())
    token = jwt.encode(
        {"sub": "mallory", "aud": "cobalt", "iat": now, "exp": now + 600, **claims}, SECRET, algorithm="HS256"
    )
    c = await Client.connect(f"ws://127.0.0.1:{port}/ws")
    welcome = await c.hello(token)
    assert welcome["tasks"] == []
    err = await c.join()
    assert (err["type"], err["code"]) == ("error", "forbidden_task")
    await c.close()


async def test_a_token_without_iat_is_refused_with_a_reason(secured: tuple[Platform, int]) -> None:
    import jwt

    _, port = secured
    token = jwt.encode(
        {"sub": "ada", "aud": "cobalt", "exp": int(time.time()) + 600, "tasks": ["lift"]},
        SECRET,
        algorithm="HS256",
    )
    c = await Client.connect(f"ws://127.0.0.1:{port}/ws")
    await c.send({"type": "hello", "token": token})
    err = await c.expect("error")
    assert (err["code"], err["fatal"]) == ("auth_invalid", True) and "iat" in err["reason"]
    await c.close()  # left open, it held the gateway's shutdown for its 10 s grace at module teardown


async def test_leave_before_any_join_answers_left(secured: tuple[Platform, int]) -> None:
    """Leave is idempotent (docs/protocol.md): a client may always send it to be sure it holds nothing."""
    plat, _ = secured
    c = await Client.connect(plat.ws_url)
    await c.hello()
    await c.send({"type": "leave"})
    assert (await c.expect("left"))["session"]
    assert (await c.join())["type"] == "assigned"  # and the session still joins
    await c.close()

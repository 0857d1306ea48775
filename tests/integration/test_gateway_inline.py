"""The gateway runs most messages where websockets parsed them (gateway.inline, gateway.connections).
What a client must still see, against a real gateway, Redis and TCP: replies in the order of its
messages, also behind a message that waits on Redis and across a burst long enough to pause reading;
messages sent in the same packet as the handshake; fragmented and binary messages; and a typed
error, not a closed connection, for a text frame that is not UTF-8.

The client is websockets' sans-I/O protocol over a plain socket, so a test decides exactly which
bytes go out in one write (several messages in one packet are what makes the inline path and the
connection's task race)."""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import AsyncIterator
from typing import Any

import pytest
from websockets.client import ClientProtocol
from websockets.frames import Frame, Opcode
from websockets.http11 import Response
from websockets.uri import parse_uri

from gateway.connections import BACKLOG_HIGH
from gateway.inline import EARLY_LIMIT
from gateway.server import run
from protocol.local import free_port
from protocol.settings import Settings


@pytest.fixture
async def gateway_port(redis_url: str) -> AsyncIterator[int]:
    port = free_port()
    ready, stop = asyncio.Event(), asyncio.Event()
    settings = Settings(redis_url=redis_url, open_mode=True)
    task = asyncio.create_task(run(settings, "127.0.0.1", port, ready, stop))
    await asyncio.wait_for(ready.wait(), 10)
    yield port
    stop.set()
    await asyncio.wait_for(task, 20)


def frame(msg: dict[str, Any] | bytes, opcode: Opcode = Opcode.TEXT, fin: bool = True) -> bytes:
    data = msg if isinstance(msg, bytes) else json.dumps(msg).encode()
    return Frame(opcode, data, fin=fin).serialize(mask=True, extensions=[])


class RawClient:
    def __init__(self, port: int) -> None:
        self.proto = ClientProtocol(parse_uri(f"ws://127.0.0.1:{port}/ws"))
        self.port = port
        self.messages: list[dict[str, Any]] = []
        self.closed: int | None = None

    async def open(self, *first: bytes) -> None:
        """Connect and send the upgrade request with `first` frames in the same write."""
        self.reader, self.writer = await asyncio.open_connection("127.0.0.1", self.port)
        self.proto.send_request(self.proto.connect())
        self.writer.write(self.proto.data_to_send()[0] + b"".join(first))

    def send(self, *frames: bytes) -> None:
        self.writer.write(b"".join(frames))  # one write: the messages arrive together

    async def receive(self, n: int, timeout: float = 10.0) -> list[dict[str, Any]]:
        async def more() -> None:
            while len(self.messages) < n and self.closed is None:
                data = await self.reader.read(65536)
                if data:
                    self.proto.receive_data(data)
                else:
                    self.proto.receive_eof()
                for event in self.proto.events_received():
                    if isinstance(event, Response):
                        assert event.status_code == 101, event
                    elif event.opcode is Opcode.TEXT:
                        self.messages.append(json.loads(event.data))
                    elif event.opcode is Opcode.CLOSE:
                        self.closed = int.from_bytes(event.data[:2], "big")
                if not data:
                    break

        await asyncio.wait_for(more(), timeout)
        got, self.messages = self.messages[:n], self.messages[n:]
        return got

    async def close(self) -> None:
        self.writer.close()
        with contextlib.suppress(ConnectionError):
            await self.writer.wait_closed()


def kinds(messages: list[dict[str, Any]]) -> list[str]:
    return [m["type"] for m in messages]


async def test_replies_keep_the_order_of_messages_behind_one_that_waits_on_redis(gateway_port: int) -> None:
    client = RawClient(gateway_port)
    # progress reads the profile from Redis; the pings behind it in the same packet need nothing
    # awaited, so only the ordering keeps their pongs behind the progress
    await client.open(frame({"type": "hello"}), frame({"type": "progress"}),
                      *(frame({"type": "ping", "t": i}) for i in range(1, 6)))
    got = await client.receive(7)
    assert kinds(got) == ["welcome", "progress", *["pong"] * 5]
    assert [m["t"] for m in got[2:]] == [1, 2, 3, 4, 5]
    # a burst past the backlog's bound (reading pauses, then resumes) behind another Redis read
    n = 3 * BACKLOG_HIGH
    pings = [frame({"type": "ping", "t": i}) for i in range(n)]
    client.send(frame({"type": "progress", "device": "gamepad"}), *pings)
    got = await client.receive(1 + n)
    assert kinds(got) == ["progress", *["pong"] * n]
    assert got[0]["device"] == "gamepad"
    assert [m["t"] for m in got[1:]] == list(range(n))
    client.send(frame({"type": "ping", "t": 99}))  # and the connection goes on inline
    assert [m["t"] for m in await client.receive(1)] == [99]
    await client.close()


async def test_fragmented_binary_and_bad_utf8_messages(gateway_port: int) -> None:
    client = RawClient(gateway_port)
    await client.open(frame({"type": "hello"}))
    assert kinds(await client.receive(1)) == ["welcome"]
    ping = json.dumps({"type": "ping", "t": 7}).encode()
    client.send(frame(ping[:5], fin=False), frame(ping[5:9], Opcode.CONT, fin=False),
                frame(ping[9:], Opcode.CONT))
    assert [(m["type"], m["t"]) for m in await client.receive(1)] == [("pong", 7)]
    client.send(frame(json.dumps({"type": "ping", "t": 8}).encode(), Opcode.BINARY))
    assert [m.get("t") for m in await client.receive(1)] == [8]
    client.send(frame(b'{"type": "ping", "t": "\xff"}'))  # not UTF-8: a typed error, the connection stays
    (err,) = await client.receive(1)
    assert err["type"] == "error" and err["code"] == "bad_json", err
    client.send(frame({"type": "ping", "t": 9}))
    assert [m.get("t") for m in await client.receive(1)] == [9]
    assert client.closed is None
    await client.close()


async def test_more_messages_in_the_handshake_packet_than_are_held_before_the_handler(
    gateway_port: int,
) -> None:
    n = EARLY_LIMIT + 8  # reading pauses at the limit and must resume once the handler is there
    client = RawClient(gateway_port)
    await client.open(frame({"type": "hello"}), *(frame({"type": "ping", "t": i}) for i in range(n)))
    got = await client.receive(1 + n)
    assert kinds(got) == ["welcome", *["pong"] * n]
    assert [m["t"] for m in got[1:]] == list(range(n))
    client.send(frame({"type": "ping", "t": 99}))
    assert [m["t"] for m in await client.receive(1)] == [99]
    await client.close()

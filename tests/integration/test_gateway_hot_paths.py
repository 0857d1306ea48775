"""The gateway's hot paths (command flush, state relay, client writes) against a real Redis and real
sockets: what a user notices is that the newest command arrives, a cleared command stays cleared,
states reach the client in order, a Redis outage neither kills the gateway nor stops commands once
Redis is back, and a client that stops reading costs a bounded buffer."""

from __future__ import annotations

import asyncio
import logging
import signal
import socket
import time
from collections.abc import Iterator

import msgspec
import pytest
import redis
import redis.asyncio as aioredis
import websockets
from websockets.asyncio.server import ServerConnection, serve

from gateway.bus import FLUSH_INTERVAL_S
from gateway.conn import OUTBOX_SIZE
from gateway.connections import SEND_BUFFER_BYTES
from gateway.lane import Lane
from gateway.server import Conn, Gateway
from gateway.session import Phase, Session
from protocol.keys import PoolKeys
from protocol.messages import SessionCommand
from protocol.registry import Registry
from protocol.settings import Settings
from tests.conftest import RedisServer

POOL = PoolKeys("lift", "local")


@pytest.fixture
def own_redis() -> Iterator[RedisServer]:
    """A private redis-server: these tests stop, restart and freeze it."""
    server = RedisServer()
    yield server
    if server.proc is not None:
        server.proc.send_signal(signal.SIGCONT)
    server.stop()


def command(seq: int) -> SessionCommand:
    return SessionCommand(seq=seq, t_sent=1.0, t_recv=2.0, mode="twist")


def stored_seq(client: redis.Redis, sid: str) -> int | None:
    raw = client.get(POOL.cmd(sid, ""))
    return None if raw is None else int(msgspec.json.decode(raw)["seq"])


async def until(cond, timeout: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.01)


async def gateway_with(redis_url: str, *sids: str, assigned: bool = False) -> tuple[Gateway, list[Conn]]:
    gw = Gateway(Settings(redis_url=redis_url, open_mode=True))
    await gw.start()
    if assigned:
        Registry(redis.Redis.from_url(redis_url)).register(POOL, "w1", len(sids), 60_000, {})
    conns = []
    for sid in sids:
        session = Session(sid, gw.verifier.verify, lambda: {"lift": {}})
        session.receive('{"type": "hello"}', 0)
        session.receive('{"type": "join", "task": "lift"}', 0)
        conn = Conn(ws=None, session=session)  # type: ignore[arg-type]
        gw.conns[sid] = conn
        if assigned:
            await gw._on_claim(conn, await gw.registry.claim(POOL, sid))
            assert session.phase is Phase.ASSIGNED
        conns.append(conn)
    return gw, conns


async def test_every_session_gets_its_newest_command(redis_url: str) -> None:
    gw, conns = await gateway_with(redis_url, "s1", "s2", "s3")
    client = redis.Redis.from_url(redis_url)
    try:
        for seq in range(1, 201):  # bursts between loop turns and flushes: only the newest must win
            for conn in conns:
                gw.bus.store(conn, command(seq))
            if seq % 7 == 0:
                await asyncio.sleep(0.001)
        await until(lambda: all(stored_seq(client, c.session.id) == 200 for c in conns), 5, "seq 200 stored")
        await asyncio.sleep(4 * FLUSH_INTERVAL_S)  # nothing older lands afterwards
        assert [stored_seq(client, c.session.id) for c in conns] == [200, 200, 200]
    finally:
        await gw.stop()


async def test_a_cleared_command_is_never_set_again_by_a_flush(redis_url: str) -> None:
    gw, (conn,) = await gateway_with(redis_url, "s1")
    client = redis.Redis.from_url(redis_url)
    try:
        for i in range(60):  # clear before, during and after the flush that carries the command
            gw.bus.store(conn, command(i + 1))
            await asyncio.sleep((i % 6) * FLUSH_INTERVAL_S / 4)
            await gw.bus.clear_commands(POOL, "s1", ("",))
            assert stored_seq(client, "s1") is None
        await asyncio.sleep(4 * FLUSH_INTERVAL_S)
        assert stored_seq(client, "s1") is None
    finally:
        await gw.stop()


async def test_states_reach_the_client_as_the_worker_wrote_them(redis_url: str) -> None:
    gw, conns = await gateway_with(redis_url, "s1", "s2", assigned=True)
    client = redis.Redis.from_url(redis_url)
    try:
        sent = {
            c.session.id: [b'{"type":"state","n":%d,"s":"%s"}' % (n, c.session.id.encode()) for n in range(5)]
            for c in conns
        }
        for sid, messages in sent.items():
            for m in messages:
                client.xadd(POOL.state(sid), {"m": m})
        states = lambda c: [m for m in c.messages() if b'"state"' in m]  # noqa: E731
        await until(lambda: all(len(states(c)) == 5 for c in conns), 5, "five states each")
        assert {c.session.id: states(c) for c in conns} == sent
    finally:
        await gw.stop()


async def test_a_redis_restart_mid_run_does_not_stop_commands_or_states(
    own_redis: RedisServer, caplog: pytest.LogCaptureFixture
) -> None:
    gw, (conn,) = await gateway_with(own_redis.url, "s1", assigned=True)
    # Housekeeping would re-home the session (the restarted Redis lost its registry: that recovery is
    # tests/integration/test_faults.py's); here only the hot paths must come back on their own.
    (housekeeping,) = [t for t in gw._tasks if t.get_name() == "housekeeping"]
    housekeeping.cancel()
    try:
        gw.bus.store(conn, command(1))
        await until(lambda: stored_seq(redis.Redis.from_url(own_redis.url), "s1") == 1, 5, "seq 1 stored")
        own_redis.stop()  # no persistence: everything in it is gone
        with caplog.at_level(logging.WARNING, "cobalt.gateway"):
            for seq in range(2, 40):
                gw.bus.store(conn, command(seq))
                await asyncio.sleep(0.02)
        assert any("command flush failed" in r.getMessage() for r in caplog.records)
        assert not any(t.done() for t in [*gw._tasks, *gw.bus.relays.values()] if t is not housekeeping)
        own_redis.start()
        client = redis.Redis.from_url(own_redis.url)
        gw.bus.store(conn, command(100))
        await until(lambda: stored_seq(client, "s1") == 100, 10, "commands flow again")
        client.xadd(POOL.state("s1"), {"m": b'{"type":"state","after":"restart"}'})  # a fresh stream
        await until(lambda: b'{"type":"state","after":"restart"}' in conn.messages(), 10, "states again")
    finally:
        await gw.stop()


async def test_a_lane_whose_server_stops_answering_reconnects(own_redis: RedisServer) -> None:
    """A frozen server (SIGSTOP: the kernel still takes the bytes) must not hang a hot loop forever."""
    client = aioredis.Redis.from_url(own_redis.url)
    lane = Lane(client, timeout_s=0.5)
    watch = asyncio.create_task(lane.watch(period_s=0.1))
    assert own_redis.proc is not None
    try:
        assert await lane.call("PING") == b"PONG"
        own_redis.proc.send_signal(signal.SIGSTOP)
        t0 = time.monotonic()
        with pytest.raises(redis.ConnectionError):
            await lane.call("SET", "frozen", "v")
        assert 0.4 < time.monotonic() - t0 < 3.0
        own_redis.proc.send_signal(signal.SIGCONT)
        assert await lane.call("SET", "k", "w") in (True, b"OK")
        assert await lane.call("GET", "k") == b"w"
        with pytest.raises(redis.ResponseError):  # an error reply leaves the lane usable
            await lane.call("INCR", "k")
        assert await lane.call("GET", "k") == b"w"
    finally:
        watch.cancel()
        await lane.close()
        await client.aclose()


async def test_a_client_gets_every_message_in_order_and_a_stalled_one_stays_bounded() -> None:
    """Direct writes (a client that keeps up) and the outbox (one that does not) keep one order,
    and a client that stops reading still only costs the outbox bound plus the write limit."""
    conns: list[Conn] = []
    ready = asyncio.Event()

    async def handler(ws: ServerConnection) -> None:
        conn = Conn(ws, Session("sid", lambda *_: None, dict))  # type: ignore[arg-type]
        conns.append(conn)
        ws.transport.get_extra_info("socket").setsockopt(
            socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES
        )
        writer = asyncio.create_task(conn.writer())
        ready.set()
        try:
            await ws.wait_closed()
        finally:
            writer.cancel()

    async with serve(handler, "127.0.0.1", 0, compression=None, write_limit=SEND_BUFFER_BYTES) as server:
        port = server.sockets[0].getsockname()[1]
        async with websockets.connect(f"ws://127.0.0.1:{port}", compression=None) as fast:
            await ready.wait()
            sent = [b'{"type":"state","n":%d}' % i for i in range(500)]
            for i, m in enumerate(sent):
                conns[0].push(m, droppable=i % 3 != 0)
                if i % 50 == 0:
                    await asyncio.sleep(0)
            got = [await asyncio.wait_for(fast.recv(decode=False), 5) for _ in sent]
            assert got == sent and conns[0].dropped == 0
        ready.clear()
        slow = await websockets.connect(f"ws://127.0.0.1:{port}", compression=None, max_queue=1)
        try:
            slow.transport.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            slow.transport.pause_reading()
            await ready.wait()
            conn = conns[1]
            frame = b'{"type":"state","pad":"' + b"x" * 500 + b'"}'
            for _ in range(3000):
                conn.push(frame, droppable=True)
                await asyncio.sleep(0)
            assert conn.dropped > 0 and len(conn.outbox) <= OUTBOX_SIZE
            assert conn.ws.transport.get_write_buffer_size() <= SEND_BUFFER_BYTES + 2 * len(frame)
            conn.push(b'{"type":"assigned"}', vital=True)  # still queued, never dropped
            assert conn.messages()[-1] == b'{"type":"assigned"}'
        finally:
            slow.transport.abort()  # it reads nothing: no closing handshake to wait for

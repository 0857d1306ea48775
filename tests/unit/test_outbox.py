"""A slow client's outbox (gateway.conn.Conn.push): bounded, oldest state dropped first, and the
messages a session hangs on (`assigned`, ...) never evicted. No socket: nothing is written."""

from __future__ import annotations

import json

from gateway.conn import HARD_LIMIT, OUTBOX_SIZE, Conn
from gateway.session import Send, Session
from protocol.messages import Assigned, Pong, error


def make() -> Conn:
    return Conn(ws=None, session=Session("sid", lambda *_: None, dict))  # type: ignore[arg-type]


def state(i: int) -> bytes:
    return json.dumps({"type": "state", "tick": i}).encode()


def kinds(conn: Conn) -> list[str]:
    return [json.loads(m)["type"] for m in conn.messages()]


def push(conn: Conn, send: Send) -> None:
    conn.push(json.dumps(send.message).encode(), vital=send.vital)


def test_a_full_outbox_drops_the_oldest_state_not_the_newest() -> None:
    conn = make()
    for i in range(OUTBOX_SIZE + 3):
        conn.push(state(i), droppable=True)
    ticks = [json.loads(m)["tick"] for m in conn.messages()]
    assert ticks == list(range(3, OUTBOX_SIZE + 3))  # the client gets the freshest state
    assert conn.dropped == 3


def test_a_message_that_is_not_state_evicts_the_oldest_state() -> None:
    conn = make()
    for i in range(OUTBOX_SIZE):
        conn.push(state(i), droppable=True)
    push(conn, Send(Pong(1.0, 2.0)))
    assert len(conn.messages()) == OUTBOX_SIZE and kinds(conn)[-1] == "pong"
    assert json.loads(conn.messages()[0])["tick"] == 1


def test_assigned_is_never_evicted() -> None:
    conn = make()
    push(conn, Send(Assigned("sid", "lift", "local", "w1", 0, {})))
    for _ in range(OUTBOX_SIZE - 1):
        push(conn, Send(error("invalid_message", "no")))
    for _ in range(10):  # a client flooding bad messages and not reading
        push(conn, Send(error("invalid_message", "again")))
        conn.push(state(0), droppable=True)  # no state to evict: the new state is dropped
    assert kinds(conn)[0] == "assigned" and len(conn.messages()) == OUTBOX_SIZE
    assert "state" not in kinds(conn)


def test_vital_messages_overflow_rather_than_vanish() -> None:
    conn = make()
    for i in range(OUTBOX_SIZE + 2):
        push(conn, Send(Assigned("sid", "lift", "local", "w1", i, {})))
    assert len(conn.messages()) == OUTBOX_SIZE + 2


def test_a_client_that_reads_nothing_cannot_grow_the_outbox_without_bound() -> None:
    conn = make()
    push(conn, Send(Assigned("sid", "lift", "local", "w1", 0, {})))
    for _ in range(10 * HARD_LIMIT):  # join/leave forever, never reading
        push(conn, Send(Assigned("sid", "lift", "local", "w1", 1, {})))
    assert len(conn.messages()) == HARD_LIMIT and json.loads(conn.messages()[0])["slot"] == 0

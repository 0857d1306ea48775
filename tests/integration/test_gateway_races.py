"""Races inside the gateway shell, against a real Redis."""

from __future__ import annotations

import redis

from gateway.server import Conn, Gateway
from gateway.session import Phase, Session
from protocol.keys import PoolKeys
from protocol.registry import Registry
from protocol.settings import Settings

POOL = PoolKeys("lift", "local")


async def test_the_join_and_the_queue_promoter_claiming_at_once_keep_the_assignment(redis_url: str) -> None:
    """Both claims get the same slot from the registry; the second answer must not undo the first
    (it did: under load, queued-then-promoted sessions were released and re-homed)."""
    Registry(redis.Redis.from_url(redis_url)).register(POOL, "w1", 2, 60_000, {})
    gw = Gateway(Settings(redis_url=redis_url, open_mode=True))
    session = Session("sid", gw.verifier.verify, lambda: {"lift": {}})
    session.receive('{"type": "hello"}', 0)
    session.receive('{"type": "join", "task": "lift"}', 0)
    conn = Conn(ws=None, session=session)  # type: ignore[arg-type]
    gw.conns[session.id] = conn
    try:
        answers = [await gw.registry.claim(POOL, "sid"), await gw.registry.claim(POOL, "sid")]
        for answer in answers:
            await gw._on_claim(conn, answer)
        assert session.phase is Phase.ASSIGNED
        assert (await gw.registry.status(POOL)).used == 1
        # A session that left while its claim was in flight does get the claim undone.
        session.leave()
        await gw._on_claim(conn, answers[0])
        assert (await gw.registry.status(POOL)).used == 0
    finally:
        await gw.stop()

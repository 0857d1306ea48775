"""One client connection in the shell: its session core and a bounded, priority-aware outbox.

A client that cannot keep up must get fresh state, not a growing backlog of stale state, and must
never lose the messages its session hangs on. So the outbox holds at most `OUTBOX_SIZE` messages and,
when full, drops the oldest *state* first; a message that is not state evicts the oldest ordinary
message (an error, a pong) only when no state is queued; a vital message (`assigned`, `queued`,
`released`, ... see `gateway.effects.VITAL`) is never evicted, and may overflow the bound (there are
only a handful per session) up to `HARD_LIMIT`: a client that reads nothing while it keeps joining
and leaving loses the new messages beyond that, rather than growing the gateway's memory. A state
that finds no state to evict is itself dropped.

Messages are queued as the UTF-8 JSON bytes they already are (the worker's encoded state, the
session's encoded structs) and go out as text frames as they are: no decode to `str` and re-encode.

A client that keeps up (nothing queued, the writer idle, nothing left in the transport's buffer:
the kernel took every byte so far) gets a message written at once, with websockets' synchronous
`broadcast` to that one connection, instead of waking the writer task for a `send` (~19 against
~11 µs per message here, most of it the write(2) both pay). Everything else goes through the
outbox and the writer as before, so the bound and the drop order above are unchanged: the direct
write only ever adds one frame to a transport buffer that was empty.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
from collections import deque
from dataclasses import dataclass, field

from websockets.asyncio.server import ServerConnection, broadcast
from websockets.exceptions import ConnectionClosed

from gateway import metrics
from gateway.session import Session
from protocol.keys import PoolKeys

OUTBOX_SIZE = 64
HARD_LIMIT = 4 * OUTBOX_SIZE  # vital messages only go past OUTBOX_SIZE, and never past this
STATE, ORDINARY, VITAL = 0, 1, 2  # outbox priorities

# Every command message needs its pool's keys: build (and validate) them once per pool, not per message.
pool_keys = functools.lru_cache(maxsize=4096)(PoolKeys)


@dataclass(eq=False)
class Conn:
    ws: ServerConnection
    session: Session
    outbox: deque[tuple[bytes, int]] = field(default_factory=deque)
    dropped: int = 0
    joined_at: float = 0.0  # seconds: when its current claim began (the assignment-time histogram)
    # The idle writer's wake-up: a bare future on the writer's loop, not an asyncio.Event, whose every
    # wait looks the running loop up again (a getpid(2) per message on CPython 3.11).
    _waiter: asyncio.Future[None] | None = None

    def push(self, data: bytes, droppable: bool = False, vital: bool = False) -> None:
        """Queue a message (UTF-8 JSON, sent as a text frame); when full, state is dropped oldest-first
        rather than buffered forever."""
        waiter = self._waiter
        if waiter is not None and not self.outbox and not self.ws.transport.get_write_buffer_size():
            # A closing connection is skipped, a failed write raised: its writer and reader see the
            # close. (try/except, not contextlib.suppress: this runs once per message.)
            try:  # noqa: SIM105
                broadcast((self.ws,), data, text=True, raise_exceptions=True)
            except ExceptionGroup:
                pass
            return
        priority = STATE if droppable else VITAL if vital else ORDINARY
        if len(self.outbox) >= HARD_LIMIT:
            self.dropped += 1
            metrics.DROPPED.inc()
            return
        if len(self.outbox) >= OUTBOX_SIZE:
            victim = self._oldest(STATE)
            if victim is None and priority != STATE:
                victim = self._oldest(ORDINARY)
            if victim is not None:
                del self.outbox[victim]
            if victim is not None or priority == STATE:
                self.dropped += 1
                metrics.DROPPED.inc()
            if victim is None and priority == STATE:
                return
        self.outbox.append((data, priority))
        waiter = self._waiter
        if waiter is not None and not waiter.done():
            waiter.set_result(None)

    def _oldest(self, priority: int) -> int | None:
        return next((i for i, (_, p) in enumerate(self.outbox) if p == priority), None)

    def messages(self) -> list[bytes]:
        """What is queued, oldest first (for tests and debugging)."""
        return [data for data, _ in self.outbox]

    async def writer(self) -> None:
        loop = asyncio.get_running_loop()
        with contextlib.suppress(ConnectionClosed):
            while True:
                while not self.outbox:
                    self._waiter = loop.create_future()
                    try:
                        await self._waiter
                    finally:
                        self._waiter = None
                data, _ = self.outbox.popleft()
                await self.ws.send(data, text=True)

    @property
    def pool(self) -> PoolKeys:
        return pool_keys(self.session.task, self.session.region)

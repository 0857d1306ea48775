"""A WebSocket connection that hands each whole client message to a callback as it is parsed.

websockets' stock path queues every data frame in an `Assembler` and wakes the handler task, whose
`recv()` takes it off again and decodes text frames to `str`: per command that is a task wake, a
loop turn and a decode before the gateway even looks at it (benchmarks/bench_ws_receive.py measures
the two paths; docs/benchmarks.md). Here the frame goes, in the same protocol callback that parsed
it, to `on_message(data: bytes)`: text and binary alike as the bytes that came (the session core
decodes them with msgspec, which checks UTF-8 and answers a bad one with a typed error instead of
websockets' 1007 close), fragments joined first (websockets' protocol already bounds a fragmented
message by `max_size`).

Messages parsed before the handler has installed its callback wait, in order, in a small list of
their own, and reading pauses past `EARLY_LIMIT` of them. Everything that is not a data frame
(pings, pongs, close) takes the stock path. `on_lost` is called once the connection is gone, so a
handler waiting for messages learns it without a `recv()` to raise.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from websockets.asyncio.server import ServerConnection
from websockets.frames import DATA_OPCODES, Frame, Opcode
from websockets.protocol import Event, State

EARLY_LIMIT = 16  # messages held before the handler's callback exists; then reading pauses


class InlineConnection(ServerConnection):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.on_message: Callable[[bytes], None] | None = None
        self.on_lost: Callable[[], None] | None = None
        self._parts: list[bytes] = []  # the fragments of a message still arriving
        self._early: list[bytes] = []  # whole messages parsed before `deliver_to`

    def deliver_to(self, on_message: Callable[[bytes], None], on_lost: Callable[[], None]) -> None:
        """From now on every whole message goes to `on_message`, first those parsed before this call."""
        early, self._early = self._early, []
        self.on_message, self.on_lost = on_message, on_lost
        if len(early) >= EARLY_LIMIT:
            self.transport.resume_reading()
        for data in early:
            on_message(data)
        if self.protocol.state is State.CLOSED:  # lost before the handler got here
            on_lost()

    def process_event(self, event: Event) -> None:
        if not isinstance(event, Frame) or event.opcode not in DATA_OPCODES or self.request is None:
            super().process_event(event)  # the handshake request, control frames
            return
        if event.opcode is Opcode.CONT:
            self._parts.append(bytes(event.data))
        else:
            self._parts = [bytes(event.data)]
        if not event.fin:
            return
        parts, self._parts = self._parts, []
        data = parts[0] if len(parts) == 1 else b"".join(parts)
        on_message = self.on_message
        if on_message is not None:
            on_message(data)
            return
        self._early.append(data)
        if len(self._early) == EARLY_LIMIT:
            self.transport.pause_reading()

    def connection_lost(self, exc: Exception | None) -> None:
        super().connection_lost(exc)
        if self.on_lost is not None:
            self.on_lost()

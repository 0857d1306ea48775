"""Which session holds which slot, and what control messages do to slots: pure bookkeeping.

The service shell feeds control-stream messages in; `SlotTable` answers which slots to reset and
keeps each slot's episode counter, so the same rules hold in tests without Redis or MuJoCo.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class SlotState:
    session: str = ""
    user: str = ""
    device: str = ""
    episode: int = 0
    step: int = 0

    @property
    def active(self) -> bool:
        return bool(self.session)


@dataclass
class SlotTable:
    n: int
    slots: list[SlotState] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.slots = [SlotState() for _ in range(self.n)]

    def apply(self, op: str, slot: int, session: str, fields: dict[str, str]) -> str | None:
        """Apply one control message; returns why the slot must be reset ("attach", "reset", ...)."""
        if not 0 <= slot < self.n:
            return None
        state = self.slots[slot]
        if op == "attach":
            self.slots[slot] = SlotState(session, fields.get("user", ""), fields.get("device", ""))
            return "attach"
        if state.session != session:
            return None  # a message for a session that no longer holds this slot
        if op == "detach":
            self.slots[slot] = SlotState()
            return "detach"
        if op in ("reset", "discard", "end"):  # each ends the episode and starts the next one
            state.episode += 1
            state.step = 0
            return op
        return None

    def detach_all(self) -> list[int]:
        held = [i for i, s in enumerate(self.slots) if s.active]
        self.slots = [SlotState() for _ in range(self.n)]
        return held

    @property
    def active(self) -> list[int]:
        return [i for i, s in enumerate(self.slots) if s.active]

    @property
    def used(self) -> int:
        return sum(1 for s in self.slots if s.active)

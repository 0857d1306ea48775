"""What the session core asks of the gateway shell: the effects `Session` returns, one type each.

Kept apart from the state machine (gateway/session.py) so the shell's dispatch and the core's rules
read on their own. Every message to the client is a typed struct of protocol/messages.py in `Send`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import msgspec

from protocol.messages import (
    Assigned,
    Error,
    Left,
    Queued,
    Released,
    RtcAnswer,
    ServerMessage,
    SessionCommand,
    Shutdown,
    StudyPlan,
    SurveySaved,
    Welcome,
)
from protocol.survey import SurveyRecord

# Never evicted from a slow client's outbox: what the session's phase hangs on.
VITAL = (Welcome, Assigned, Queued, Released, Left, Shutdown, RtcAnswer, StudyPlan, SurveySaved)


@dataclass(frozen=True)
class Send:
    msg: ServerMessage

    @property
    def message(self) -> dict[str, Any]:
        """The message as JSON-shaped builtins (what the client decodes)."""
        out: dict[str, Any] = msgspec.to_builtins(self.msg)
        return out

    @property
    def vital(self) -> bool:
        return isinstance(self.msg, VITAL)

    @property
    def error_code(self) -> str | None:
        return self.msg.code if isinstance(self.msg, Error) else None


@dataclass(frozen=True)
class ClaimSlot:
    task: str
    region: str
    device: str
    front: bool = False  # re-homing after a worker loss goes ahead of newcomers


@dataclass(frozen=True)
class StoreCommand:
    command: SessionCommand


@dataclass(frozen=True)
class Control:
    op: str  # reset | discard | end | keyframe
    fields: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True)
class RefreshCatalog:
    """Re-read the task catalog and pools now, then call `Session.catalog_refreshed()`."""


@dataclass(frozen=True)
class Release:
    pass


@dataclass(frozen=True)
class UndoClaim:
    """A claim answered after the session left: give the slot straight back."""


@dataclass(frozen=True)
class Assignment:
    """The session got its slot: count it, and relay its pool's state."""

    task: str
    region: str


@dataclass(frozen=True)
class StartVideo:
    """Answer this SDP offer with the video of exactly this session (never another one's frames)."""

    sdp: str
    session: str
    task: str
    region: str
    worker: str
    slot: int


@dataclass(frozen=True)
class StopVideo:
    session: str


@dataclass(frozen=True)
class ReportLatency:
    task: str
    region: str
    rtt_ms: float | None
    frame_ms: float | None


@dataclass(frozen=True)
class LoadProfile:
    """Read the user's curriculum profile and hand it to `Session.profile_loaded` (a gated join)."""

    user: str


@dataclass(frozen=True)
class LoadProgress:
    """Read the user's profile and hand it to `Session.progress_loaded` (the onboarding view)."""

    user: str
    device: str


@dataclass(frozen=True)
class StoreSurvey:
    """Append the validated answers to the user's surveys list, then call `Session.survey_stored`."""

    record: SurveyRecord


@dataclass(frozen=True)
class Close:
    code: int
    reason: str


Effect = (
    Send
    | ClaimSlot
    | StoreCommand
    | Control
    | Release
    | RefreshCatalog
    | UndoClaim
    | Assignment
    | StartVideo
    | StopVideo
    | ReportLatency
    | LoadProfile
    | StoreSurvey
    | LoadProgress
    | Close
)


class TokenBucket:
    """Allows `rate` events per second with bursts of `burst`; time is passed in (seconds)."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate, self.burst = rate, burst
        self.tokens: float = burst
        self.last: float | None = None

    def allow(self, now: float) -> bool:
        if self.last is not None:
            self.tokens = min(self.burst, self.tokens + (now - self.last) * self.rate)
        self.last = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False

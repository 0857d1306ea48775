"""What the session core asks of the gateway shell: the effects `Session` returns, one type each.

Kept apart from the state machine (gateway/session.py) so the shell's dispatch and the core's rules
read on their own. Every message to the client is a typed struct of protocol/messages.py in `Send`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import msgspec

from protocol.messages import (
    Arms,
    Assigned,
    ConsentSaved,
    Error,
    Left,
    PairCode,
    Paired,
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
VITAL = (
    *(Welcome, Assigned, Queued, Released, Left, Shutdown, RtcAnswer),
    *(Paired, PairCode, Arms, StudyPlan, SurveySaved, ConsentSaved),  # pairing and study mode hang on these
)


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
    arm: str = ""  # the command key's arm (`PoolKeys.cmd(session, arm)`): "" for the task's first arm


@dataclass(frozen=True)
class Control:
    op: str  # reset | discard | end | keyframe | estop | pair | unpair
    fields: tuple[tuple[str, str], ...] = ()
    # Where it goes when the session no longer says (a device that left: its unpair); "": the session's
    target: tuple[str, int, str] | None = None  # (worker, slot, session)


@dataclass(frozen=True)
class RefreshCatalog:
    """Re-read the task catalog and pools now, then call `Session.catalog_refreshed()`."""


@dataclass(frozen=True)
class Release:
    """Give the session's slot back. `session`: a shared session's id, released by the last of its
    devices to leave (a paired device no longer carries that id once it left); "" for this session."""

    session: str = ""


@dataclass(frozen=True)
class IssuePairCode:
    """Make a fresh pairing code for `arm` of this session (user, session, task, region, arm, expiry
    `ttl_s`), register this device as the session's primary member, then call
    `Session.pair_code_issued(code, arm, ttl_s)`."""

    arm: str
    ttl_s: float


@dataclass(frozen=True)
class ConsumePairCode:
    """Consume `code` atomically for this user (and `session` when the client named one), then call
    `Session.pair_code_consumed(status, record)`."""

    code: str
    session: str | None


@dataclass(frozen=True)
class JoinArm:
    """Become the member driving `arm` of `session` in pool task/region (refused when another device
    took it or the session ended), then call `Session.arm_joined(status, where, last_seq)` with the seq
    of the arm's latest command (`key`: its command key's arm part; -1: none)."""

    task: str
    region: str
    session: str
    arm: str
    key: str = ""


@dataclass(frozen=True)
class LeaveMember:
    """Remove this device from `session`'s members (`field`: "primary" or "arm:<arm>", removed only while
    `member` still holds it), then call `Session.member_left(remaining, session)`."""

    session: str
    field: str
    member: str


@dataclass(frozen=True)
class ClearCommands:
    """Delete the latest commands of these arms (`PoolKeys.cmd(session, arm)` arm parts), unflushed
    ones included: a device that left no longer drives them, and a reset, discard or end starts an
    episode no earlier command may drive; the arms hold still until a device commands them."""

    session: str
    arms: tuple[str, ...]


@dataclass(frozen=True)
class MembersChanged:
    """Ownership of `session`'s arms changed: re-read its members and tell every local device of it."""

    session: str


@dataclass(frozen=True)
class FollowState:
    """Relay the state stream of this (paired) connection's session to it (no new slot is counted)."""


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
    viewer: str = ""  # a paired device's own key (several devices of one session watch it); "": session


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
class LoadConsent:
    """Read whether the user agreed to the study's consent, then call `Session.consent_loaded`."""

    user: str
    study: str


@dataclass(frozen=True)
class StoreConsent:
    """Store the participant's consent (time and text) with the user, then call `Session.consent_stored`."""

    user: str
    study: str
    text: str
    t: float


@dataclass(frozen=True)
class Close:
    code: int
    reason: str


Effect = (
    IssuePairCode
    | ConsumePairCode
    | JoinArm
    | LeaveMember
    | MembersChanged
    | ClearCommands
    | FollowState
    | Send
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
    | LoadConsent
    | StoreConsent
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

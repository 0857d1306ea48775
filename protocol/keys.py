"""Redis key layout: the one place every service learns where things live.

Every key of a pool (one task in one region) carries the hash tag `{task:region}`, so the Lua
scripts that touch several of them stay on one Redis Cluster slot and the layout runs unchanged on
a cluster. docs/protocol.md describes each key.
"""

from __future__ import annotations

from dataclasses import dataclass

from protocol.messages import valid_name

PREFIX = "cobalt"
POOLS = f"{PREFIX}:pools"  # set of "task:region" names that ever had a worker
REVOKED = f"{PREFIX}:revoked"  # set of revoked token ids (jti)
REVOKED_USERS = f"{PREFIX}:revoked_users"  # hash user -> time (s): tokens issued before it are revoked


def user_sessions(user: str) -> str:
    """sorted set session id -> lease expiry (ms) of the user's live sessions, on every gateway."""
    return f"{PREFIX}:user:{user}:sessions"


def user_profile(user: str) -> str:
    """hash "task|device" -> JSON curriculum entry (best/last score, attempts, resets, last metrics):
    the user's proficiency, written by workers when a scored episode ends, read by the gateway's
    gating (protocol/profile.py). No TTL: it outlives sessions and gateway restarts."""
    return f"{PREFIX}:user:{user}:profile"


def user_attempts(user: str) -> str:
    """list of JSON curriculum attempts (task, device, reason, time, metrics), oldest first: the
    history the profile summarises, written by workers in the same transaction as the profile and
    read by `cobalt study report` (pre- and post-test). No TTL."""
    return f"{PREFIX}:user:{user}:attempts"


def user_surveys(user: str) -> str:
    """list of JSON questionnaire answers (protocol/survey.py `SurveyRecord`), oldest first, written
    by the gateway before it answers `survey_saved`. No TTL: study data outlives every service."""
    return f"{PREFIX}:user:{user}:surveys"


def user_consent(user: str) -> str:
    """hash study -> JSON {"t": unix s, "text": the consent text agreed to}: the study participant's
    consent, written by the gateway before it answers `consent_saved`, read at `hello`. No TTL."""
    return f"{PREFIX}:user:{user}:consent"


def pair_code(code: str) -> str:
    """string (JSON: user, session, task, region, arm, expires ms) for one pairing code, with a TTL;
    consumed atomically by protocol/pairing.py. Not pool-scoped: the joining device knows only the code."""
    return f"{PREFIX}:pair:{code}"


PAIR_CODE_TTL_S = 120.0  # default lifetime of a pairing code (COBALT_PAIR_CODE_TTL_S)

TASKS = f"{PREFIX}:tasks"  # hash task name -> JSON task info, written by workers (the catalog)


@dataclass(frozen=True)
class PoolKeys:
    task: str
    region: str

    def __post_init__(self) -> None:
        if not (valid_name(self.task) and valid_name(self.region)):
            raise ValueError(f"invalid pool name {self.task!r}/{self.region!r}")

    @property
    def name(self) -> str:
        return f"{self.task}:{self.region}"

    @property
    def base(self) -> str:
        return f"{PREFIX}:{{{self.task}:{self.region}}}"

    # -- worker registry (owned by the slot scripts in protocol/registry.py)
    @property
    def capacity(self) -> str:
        """hash worker id -> number of slots; a worker exists in the pool while it is here."""
        return f"{self.base}:capacity"

    @property
    def used(self) -> str:
        """sorted set worker id -> used slots; packed placement reads it."""
        return f"{self.base}:used"

    @property
    def draining(self) -> str:
        """set of worker ids that take no new sessions."""
        return f"{self.base}:draining"

    @property
    def queue(self) -> str:
        """sorted set session id -> enqueue time (ms): the demand signal."""
        return f"{self.base}:queue"

    @property
    def ticket(self) -> str:
        """counter beside the queue: a strictly increasing ticket keeps arrival order (ms clocks tie)."""
        return f"{self.base}:queue:ticket"

    @property
    def sessions(self) -> str:
        """hash session id -> "worker:slot" for every assigned session."""
        return f"{self.base}:sessions"

    def free(self, worker: str) -> str:
        """set of the worker's free slot numbers."""
        return f"{self.base}:free:{worker}"

    def alive(self, worker: str) -> str:
        """heartbeat key with a TTL; the worker is dead once it expires."""
        return f"{self.base}:alive:{worker}"

    def worker(self, worker: str) -> str:
        """hash: the worker's record (host, pid, pod, slots, started, tick stats)."""
        return f"{self.base}:worker:{worker}"

    def control(self, worker: str) -> str:
        """stream of attach/detach/reset/end/keyframe messages for the worker."""
        return f"{self.base}:control:{worker}"

    # -- per session
    def cmd(self, session: str, arm: str = "") -> str:
        """latest command of the session's arm (a plain value: the newest wins, never a backlog).

        `arm == ""` is the task's first arm (every single-arm task): today's key; any other arm of a
        multi-arm task has its own key beside it, so each arm keeps latest-value semantics."""
        if arm and not valid_name(arm):
            raise ValueError(f"invalid arm name {arm!r}")
        return f"{self.base}:cmd:{session}:{arm}" if arm else f"{self.base}:cmd:{session}"

    def state(self, session: str) -> str:
        """stream of state messages for the session, capped at STATE_MAXLEN."""
        return f"{self.base}:state:{session}"

    def frames(self, session: str) -> str:
        """stream of encoded video access units for the session, capped at FRAMES_MAXLEN."""
        return f"{self.base}:frames:{session}"

    def session(self, session: str) -> str:
        """hash: who holds the session (user, device, gateway, created)."""
        return f"{self.base}:session:{session}"

    def members(self, session: str) -> str:
        """hash of a session's devices once it paired one: "primary" -> "1" while the first device is
        connected, "arm:<arm>" -> connection id of the paired device driving that arm. The slot is
        released when the last member leaves (protocol/pairing.py)."""
        return f"{self.base}:members:{session}"


STATE_MAXLEN = 64
FRAMES_MAXLEN = 64
CONTROL_MAXLEN = 1000
CMD_TTL_MS = 60_000  # a command key outlives its session by at most this


def parse_pool(name: str) -> PoolKeys:
    task, _, region = name.partition(":")
    return PoolKeys(task, region or "local")

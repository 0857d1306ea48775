"""The session state machine of one client connection: pure, no sockets, Redis or clock.

`receive()` takes one raw client message and the current time and returns effects for the shell
(gateway/connections.py and gateway/bus.py) to carry out: messages to send, a slot to claim, a
command to store, a control message for the worker, a release, a close. What the shell learns comes
back in the same way and the session decides what follows: claim results (`claimed()`, including a
claim that raced a leave and must be undone), worker loss (`lost()`), the video answer or its failure
(`video_answered()`, `video_failed()`), the user's curriculum profile for a gated join
(`profile_loaded()`, gateway/gating.py), Redis being unavailable (`redis_unavailable()`), the gateway
draining (`draining()`) or ending the session (`terminate()`). Every message the client gets is a
typed struct of protocol/messages.py; every bad message becomes a typed error; only auth errors close.

Pairing (docs/protocol.md, "Pairing"): an assigned device asks for a code for one arm
(`pair_request` -> `IssuePairCode` -> `pair_code_issued()`); a second connection of the same user sends
`pair_join` instead of `join` (`ConsumePairCode` -> `pair_code_consumed()` -> `JoinArm` ->
`arm_joined()`) and then drives only that arm (gateway/arms.py routes every `cmd`/`gripper`). Once
paired, a session's devices are members in Redis: each one leaving removes itself (`LeaveMember` ->
`member_left()`), and only the last one gives the slot back, so the other device keeps driving.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from enum import StrEnum
from typing import Any

import msgspec

from gateway.arms import ArmRouter, arm_key, arms_of, paired_arms
from gateway.auth import Identity
from gateway.effects import (
    Assignment,
    ClaimSlot,
    ClearCommands,
    Close,
    ConsumePairCode,
    Control,
    Effect,
    FollowState,
    IssuePairCode,
    JoinArm,
    LeaveMember,
    LoadConsent,
    LoadProfile,
    LoadProgress,
    MembersChanged,
    RefreshCatalog,
    Release,
    ReportLatency,
    Send,
    StartVideo,
    StopVideo,
    StoreCommand,
    StoreConsent,
    StoreSurvey,
    TokenBucket,
    UndoClaim,
)
from gateway.gating import Policy, Profile
from gateway.onboarding import progress
from protocol.keys import PAIR_CODE_TTL_S
from protocol.messages import (
    DEVICES,
    MAX_MESSAGE_BYTES,
    PROTOCOL_VERSION,
    Arms,
    Assigned,
    ClientLimits,
    Cmd,
    Consent,
    ConsentSaved,
    Discard,
    End,
    ErrorCode,
    Estop,
    FrameClock,
    Gripper,
    Hello,
    Join,
    Latency,
    Leave,
    Left,
    PairCode,
    Paired,
    PairJoin,
    PairRequest,
    Ping,
    Pong,
    ProgressRequest,
    ProtocolError,
    Queued,
    Released,
    Reset,
    RtcAnswer,
    RtcClose,
    RtcOffer,
    SessionCommand,
    Shutdown,
    StudyPlan,
    StudyStep,
    Survey,
    SurveySaved,
    View,
    Welcome,
    error,
    parse_client_message,
)
from protocol.pairing import PRIMARY, PRIMARY_HOLDER
from protocol.study import Assignment as StudyAssignment
from protocol.study import Study, plan
from protocol.survey import TLX_PAIRS, TLX_SUBSCALES, SurveyError, SurveyRecord, validate

COMMAND_RATE_HZ = 20.0
RATE_LIMIT_FACTOR = 2.0  # commands beyond 2x the control rate are dropped
READ_RATE_HZ, READ_BURST = 2.0, 10.0  # progress and survey messages: a page needs a few, not a stream
MAX_PAIR_FAILURES = 5  # failed `pair_join`s per connection before it must reconnect (no code guessing)
# A paired device's seqs go to the worker this far above the arm's last command: the first device, on
# another gateway, may send a few more before it hears of the pairing (<= 40/s for ~0.25 s), and
# none of the new device's commands may look older than those (the worker drops lower seqs).
SEQ_GAP = 1_000_000
_PAIR_REFUSALS = {
    "forbidden_user": (ErrorCode.PAIR_FORBIDDEN, "this pairing code belongs to another user"),
    "wrong_session": (ErrorCode.PAIR_FORBIDDEN, "this pairing code is for another session"),
    "expired": (ErrorCode.PAIR_INVALID, "this pairing code has expired; ask for a new one"),
    "taken": (ErrorCode.PAIR_INVALID, "another device already drives that arm"),
    "ended": (ErrorCode.PAIR_INVALID, "the session of this pairing code has ended"),
}


class Phase(StrEnum):
    NEW = "new"  # connected, no hello yet
    READY = "ready"  # authenticated, not joined
    QUEUED = "queued"
    ASSIGNED = "assigned"
    CLOSED = "closed"


def served_regions(pool_names: Iterable[str]) -> dict[str, frozenset[str]]:
    """task -> regions, from the `task:region` names of `cobalt:pools`."""
    out: dict[str, set[str]] = {}
    for name in pool_names:
        task, _, region = name.partition(":")
        if region:
            out.setdefault(task, set()).add(region)
    return {t: frozenset(r) for t, r in out.items()}


class Session:
    """One client's session: hello -> join -> (queued ->) assigned -> cmd... -> leave."""

    def __init__(
        self,
        session_id: str,
        authenticate: Callable[[str | None, float], Identity],
        catalog: Callable[[], Mapping[str, Mapping[str, Any]]],
        pools: Callable[[], Mapping[str, frozenset[str]]] | None = None,
        gating: Policy | None = None,
        study: Study | None = None,
        assignments: Mapping[str, StudyAssignment] | None = None,
        pair_ttl_s: float = PAIR_CODE_TTL_S,
    ) -> None:
        """`catalog`: task -> task_info; `pools`: task -> the regions a worker serves it in (None:
        regions are not checked). Both are the shell's latest copy from Redis. `study` and its
        `assignments` (protocol/study.py): the gateway's study mode, None without one. `pair_ttl_s`:
        how long a pairing code this session issues stays valid."""
        self.id = session_id  # the session this connection drives (a paired device: the shared one)
        self.conn_id = session_id  # this connection's own id (its member id once paired)
        self._authenticate = authenticate
        self._catalog = catalog
        self._pools = pools
        self._pending_join: Join | None = None  # a join that missed the catalog, waiting for a refresh
        self._gating = gating or Policy()
        self._gated_join: Join | None = None  # a join waiting for the user's profile (`profile_loaded`)
        self._study = study
        self._assignments = assignments or {}
        self._surveys_due: set[tuple[str, str, str]] = set()  # (block, device, questionnaire) of the plan
        self._consented = False  # an enrolled participant agreed to the consent text (read at hello)
        self.phase = Phase.NEW
        self.identity: Identity | None = None
        self.task = self.region = self.device = ""
        self.worker, self.slot = "", -1
        self.router = ArmRouter()  # which arms this connection drives, and each one's latest command
        self.member = ""  # "" until the session has members (pairing); then PRIMARY or "arm:<arm>"
        self._rejoins = 0  # a first device that left a shared session joins the next one under a new id
        self._pair_ttl_s = pair_ttl_s
        self._pair_failures = 0
        self._pairing: tuple[str, str, str, str] | None = None  # (task, region, session, arm) being joined
        self._pair_device = "phone"
        self._seq_base = 0  # added to this connection's seqs on the way to the worker (paired: SEQ_GAP)
        self.last_seq = -1
        self.commands_dropped = 0
        self.errors: dict[str, int] = {}
        self._bucket = TokenBucket(COMMAND_RATE_HZ * RATE_LIMIT_FACTOR, COMMAND_RATE_HZ)
        # `progress` and `survey` each cost a Redis round trip: a client cannot make the gateway spin on them
        self._reads = TokenBucket(READ_RATE_HZ, READ_BURST)
        self._warned_rate = False
        self.video = False  # a peer connection was asked for; it is closed when the slot goes

    # ------------------------------------------------------------ input from the client
    def receive(self, raw: str | bytes, now_ms: float) -> list[Effect]:
        if self.phase is Phase.CLOSED:
            return []
        try:
            msg = parse_client_message(raw)
            return self._handle(msg, now_ms)
        except ProtocolError as err:
            return self._error(err.code, err.reason)

    def _check_expiry(self, now_ms: float) -> None:
        if self.identity and self.identity.expires is not None and self.identity.expires * 1000 <= now_ms:
            raise ProtocolError(ErrorCode.AUTH_EXPIRED, "token expired during the session")

    def _error(self, code: str, reason: str) -> list[Effect]:
        self.errors[code] = self.errors.get(code, 0) + 1
        effects: list[Effect] = [Send(error(code, reason))]
        if code in ErrorCode.FATAL:
            effects += self._close(4001, reason)
        return effects

    def _handle(self, msg: Any, now_ms: float) -> list[Effect]:
        if type(msg) is Cmd and self.phase is Phase.ASSIGNED:  # 20 a second per operator: straight
            self._check_expiry(now_ms)  # there, past the other types' tests (the same checks apply)
            return self._command(msg, now_ms)
        if isinstance(msg, Hello):
            return self._hello(msg, now_ms)
        if self.phase is Phase.NEW:
            raise ProtocolError(ErrorCode.NOT_AUTHENTICATED, "send 'hello' with your token first")
        if isinstance(msg, Estop):  # ahead of everything else: no expiry check, no rate limit, no queue
            if self.phase is not Phase.ASSIGNED:
                raise ProtocolError(ErrorCode.NOT_ASSIGNED, "no arm to stop: this session holds no slot")
            return [Control("estop")]
        self._check_expiry(now_ms)
        if isinstance(msg, Ping):
            return [Send(Pong(msg.t, now_ms))]
        if isinstance(msg, Join):
            return self._join(msg)
        if isinstance(msg, PairJoin):
            return self._pair_join(msg)
        if isinstance(msg, Leave):
            return [*self.leave(), Send(Left(self.id))]
        if isinstance(msg, Survey | ProgressRequest) and not self._reads.allow(now_ms / 1000.0):
            raise ProtocolError(
                ErrorCode.RATE_LIMITED, f"at most {READ_RATE_HZ:g} progress/survey messages per second"
            )
        if isinstance(msg, Survey):  # in any phase after hello: between blocks the user holds no slot
            return self._survey(msg, now_ms)
        if isinstance(msg, Consent):
            return self._consent(msg, now_ms)
        if isinstance(msg, ProgressRequest):
            assert self.identity is not None
            return [LoadProgress(self.identity.user, msg.device)]
        if self.phase is Phase.READY:
            raise ProtocolError(ErrorCode.NOT_JOINED, f"'{type(msg).__name__.lower()}' needs a joined task")
        if self.phase is Phase.QUEUED:
            raise ProtocolError(ErrorCode.NOT_ASSIGNED, "you are queued; commands start once assigned")
        if isinstance(msg, Cmd):
            return self._command(msg, now_ms)
        if isinstance(msg, Gripper):
            arm = self.router.route(msg.arm)
            self.router.gripper[arm] = msg.closed
            return [StoreCommand(self._with_gripper(arm, now_ms), self.router.key_of(arm))]
        if isinstance(msg, PairRequest):
            return self._pair_request(msg)
        if isinstance(msg, Reset):
            return self._next_episode(Control("reset"))
        if isinstance(msg, Discard):
            return self._next_episode(Control("discard"))
        if isinstance(msg, RtcOffer):
            return self._rtc_offer(msg)
        if isinstance(msg, RtcClose):
            return self._stop_video()
        if isinstance(msg, Latency):
            return [ReportLatency(self.task, self.region, msg.rtt_ms, msg.frame_ms)]
        if isinstance(msg, End):
            verdict = "" if msg.success is None else str(int(msg.success))
            return self._next_episode(Control("end", (("operator_success", verdict),)))
        if isinstance(msg, View):
            return self._view(msg)
        raise ProtocolError(ErrorCode.UNKNOWN_TYPE, f"unhandled message {type(msg).__name__}")

    def _next_episode(self, control: Control) -> list[Effect]:
        """Reset, discard and end start the next episode: every arm's latest command is deleted first,
        so none sent before the click drives the new one (a held key's last twist moved the fresh arm
        for up to the dead-man time, and that motion made an idle episode count as a demo:
        docs/metrics.md, "What counts as a demo"). A later gripper change starts from a still arm."""
        self.router.last.clear()
        return [ClearCommands(self.id, self.router.keys_of(self.router.arms)), control]

    def _view(self, msg: View) -> list[Effect]:
        """Switch or tile the video's cameras: only the task's own (its catalog entry lists them)."""
        cameras = list(self._catalog().get(self.task, {}).get("cameras") or ())
        unknown = [c for c in msg.cameras if c not in cameras]
        if unknown:
            raise ProtocolError(
                ErrorCode.INVALID, f"camera {unknown[0]!r} is not one of {self.task}'s cameras {cameras}"
            )
        return [Control("view", (("cameras", ",".join(msg.cameras)),))]

    def _hello(self, msg: Hello, now_ms: float) -> list[Effect]:
        if self.phase is not Phase.NEW:
            raise ProtocolError(ErrorCode.INVALID, "already said hello")
        self.identity = self._authenticate(msg.token, now_ms / 1000.0)
        self.phase = Phase.READY
        tasks = sorted(t for t in self._catalog() if self.identity.may_drive(t))
        limits = ClientLimits(MAX_MESSAGE_BYTES, COMMAND_RATE_HZ)
        regions = {t: sorted(self._regions_of(t) or ()) for t in tasks} if self._pools is not None else {}
        welcome = Welcome(
            self.identity.user, self.id, tasks, PROTOCOL_VERSION, list(DEVICES), limits, regions
        )
        return [Send(welcome), *self._study_plan()]

    def _participant(self) -> StudyAssignment | None:
        """This user's assignment in the gateway's study; None without a study or when not enrolled."""
        if self._study is None or self.identity is None:
            return None
        return self._assignments.get(self.identity.user)

    def _study_plan(self) -> list[Effect]:
        """An enrolled participant of the gateway's study gets their plan once the shell has read
        whether they agreed to the consent before (`consent_loaded`)."""
        assert self.identity is not None
        if self._participant() is None or self._study is None:
            return []
        return [LoadConsent(self.identity.user, self._study.name)]

    def consent_loaded(self, given: bool) -> list[Effect]:
        """The stored consent (or none): send the plan, which says whether consent is still to give."""
        study, who = self._study, self._participant()
        if study is None or who is None or self.phase is Phase.CLOSED:
            return []
        self._consented = self._consented or given
        mine = plan(study, who)
        self._surveys_due = {(s.block, s.device, s.questionnaire) for s in mine if s.phase == "survey"}
        steps = [StudyStep(**msgspec.structs.asdict(s)) for s in mine]
        pairs = [list(p) for p in TLX_PAIRS] if study.tlx_pairs else []
        msg = StudyPlan(
            study.name, who.participant, who.condition, list(who.devices), steps, study.consent,
            list(TLX_SUBSCALES), pairs, study.likert.scale, dict(study.likert.items), self._consented,
        )  # fmt: skip
        return [Send(msg)]

    def _consent(self, msg: Consent, now_ms: float) -> list[Effect]:
        study, who = self._study, self._participant()
        if study is None:
            raise ProtocolError(ErrorCode.INVALID, "consent: this gateway runs no study")
        if msg.study != study.name:
            raise ProtocolError(
                ErrorCode.INVALID, f"study: this gateway runs study {study.name!r}, not {msg.study!r}"
            )
        if who is None:
            raise ProtocolError(ErrorCode.INVALID, f"you are not a participant of study {study.name!r}")
        assert self.identity is not None
        return [StoreConsent(self.identity.user, study.name, study.consent, now_ms / 1000.0)]

    def consent_stored(self, study: str) -> list[Effect]:
        """The consent is stored with the user: joins are admitted from now on."""
        self._consented = True
        return [Send(ConsentSaved(study))]

    def _require_consent(self) -> None:
        """In study mode an enrolled participant joins nothing before agreeing to the consent text."""
        if self._participant() is not None and not self._consented:
            assert self._study is not None
            raise ProtocolError(
                ErrorCode.CONSENT_REQUIRED,
                f"study {self._study.name!r}: read the consent text and press 'I agree' (send 'consent') "
                "before starting",
            )

    def _survey(self, msg: Survey, now_ms: float) -> list[Effect]:
        assert self.identity is not None
        study = self._study
        if study is not None and msg.study != study.name:
            raise ProtocolError(
                ErrorCode.INVALID_SURVEY, f"study: this gateway runs study {study.name!r}, not {msg.study!r}"
            )
        if study is not None and (msg.block, msg.device, msg.kind) not in self._surveys_due:
            if not self._surveys_due:
                why = f"you are not a participant of study {study.name!r}"
            else:
                due = ", ".join(sorted({f"{b} with {d}" for b, d, _ in self._surveys_due}))
                why = f"block/device: your plan has no {msg.kind} after {msg.block} with {msg.device} ({due})"
            raise ProtocolError(ErrorCode.INVALID_SURVEY, why)
        try:
            record = validate(
                user=self.identity.user, study=msg.study, block=msg.block, device=msg.device, kind=msg.kind,
                t=now_ms / 1000.0, ratings=msg.ratings, pairs=msg.pairs, answers=msg.answers,
                likert=study.likert if study is not None else None,
            )  # fmt: skip
        except SurveyError as exc:
            raise ProtocolError(ErrorCode.INVALID_SURVEY, str(exc)) from None
        return [StoreSurvey(record)]

    def progress_loaded(self, device: str, profile: Profile) -> list[Effect]:
        """The user's profile for the onboarding view: their progress over the tasks they may drive."""
        assert self.identity is not None
        catalog = {t: i for t, i in self._catalog().items() if self.identity.may_drive(t)}
        return [Send(progress(catalog, self._gating, device, profile))]

    def survey_stored(self, record: SurveyRecord) -> list[Effect]:
        """The shell stored the answers: confirm, so the client can drop its copy."""
        return [Send(SurveySaved(record.kind, record.study, record.block, record.device, record.score))]

    def _regions_of(self, task: str) -> frozenset[str] | None:
        return None if self._pools is None else self._pools().get(task, frozenset())

    def _join(self, msg: Join, refreshed: bool = False) -> list[Effect]:
        if self.phase in (Phase.QUEUED, Phase.ASSIGNED) or self._pairing is not None:
            raise ProtocolError(ErrorCode.ALREADY_JOINED, f"already joined {self.task}; leave first")
        catalog = self._catalog()
        regions = self._regions_of(msg.task)
        missed = msg.task not in catalog or (regions is not None and msg.region not in regions)
        if missed and not refreshed:
            # A worker may have registered since the shell's last read (the first seconds of a
            # platform): ask for a fresh catalog before answering unknown_task / unknown_region.
            self._pending_join = msg
            return [RefreshCatalog()]
        if msg.task not in catalog:
            known = ", ".join(sorted(catalog)) or "none yet"
            raise ProtocolError(ErrorCode.UNKNOWN_TASK, f"unknown task {msg.task!r}; known: {known}")
        assert self.identity is not None
        if not self.identity.may_drive(msg.task):
            raise ProtocolError(ErrorCode.FORBIDDEN_TASK, f"your token does not allow task {msg.task!r}")
        self._require_consent()
        if regions is not None and msg.region not in regions:
            served = ", ".join(sorted(regions)) or "none"
            raise ProtocolError(
                ErrorCode.UNKNOWN_REGION,
                f"no worker serves {msg.task!r} in region {msg.region!r}; regions with workers: {served}",
            )
        if self._gating.requirements(msg.task):  # decided once the shell has read the profile
            self._gated_join = msg
            return [LoadProfile(self.identity.user)]
        return self._queue(msg)

    def _queue(self, msg: Join) -> list[Effect]:
        self.task, self.region, self.device = msg.task, msg.region, msg.device
        self.phase = Phase.QUEUED
        return [ClaimSlot(msg.task, msg.region, msg.device)]

    def profile_loaded(self, profile: Profile) -> list[Effect]:
        """The user's curriculum profile for the gated join: queue it, or refuse with what to do next."""
        msg, self._gated_join = self._gated_join, None
        if msg is None or self.phase is not Phase.READY:
            return []  # the join was superseded (left, closed) while the profile was read
        why = self._gating.check(msg.task, msg.device, profile)
        if why is not None:
            return self._error(ErrorCode.NOT_QUALIFIED, why)
        return self._queue(msg)

    def _command(self, msg: Cmd, now_ms: float) -> list[Effect]:
        if not self._bucket.allow(now_ms / 1000.0):
            self.commands_dropped += 1
            if self._warned_rate:
                return []
            self._warned_rate = True
            return self._error(
                ErrorCode.RATE_LIMITED,
                f"over {COMMAND_RATE_HZ * RATE_LIMIT_FACTOR:.0f} "
                "commands/s: extra commands are dropped (warned once)",
            )
        arm = self.router.route(msg.arm)  # unknown_arm / not_your_arm: dropped, seq untouched
        if msg.seq <= self.last_seq:
            return []  # stale or duplicate: latest-value semantics keep only newer commands
        self.last_seq = msg.seq
        command = SessionCommand(
            seq=msg.seq + self._seq_base,
            t_sent=msg.t,
            t_recv=now_ms,
            mode=msg.mode,
            pose=msg.pose,
            engaged=msg.engaged,
            twist=msg.twist,
            gripper_closed=self.router.gripper.get(arm, False),
            frame=msg.frame,
        )
        self.router.last[arm] = command
        return [StoreCommand(command, self.router.key_of(arm))]

    def _rtc_offer(self, msg: RtcOffer) -> list[Effect]:
        """A new offer replaces any earlier peer connection; the video is always this session's own."""
        effects = self._stop_video()
        self.video = True
        # The media shell asks the worker for an IDR once the track starts reading (not before:
        # a keyframe published while DTLS is still connecting would be missed).
        viewer = self.conn_id if self.conn_id != self.id else ""
        effects.append(StartVideo(msg.sdp, self.id, self.task, self.region, self.worker, self.slot, viewer))
        return effects

    def _stop_video(self) -> list[Effect]:
        if not self.video:
            return []
        self.video = False
        return [StopVideo(self.conn_id)]

    def _with_gripper(self, arm: str, now_ms: float) -> SessionCommand:
        """The arm's last command with its new gripper state (a gripper change alone holds it still)."""
        last = self.router.last.get(arm) or SessionCommand(
            seq=max(self.last_seq, 0) + self._seq_base, t_sent=now_ms, t_recv=now_ms, mode="twist"
        )
        command = msgspec.structs.replace(last, gripper_closed=self.router.gripper.get(arm, False))
        self.router.last[arm] = command
        return command

    # ------------------------------------------------------------ pairing
    def _pair_request(self, msg: PairRequest) -> list[Effect]:
        if self.router.bound is not None:
            raise ProtocolError(ErrorCode.INVALID, "a paired device cannot pair others; ask the first device")
        arm = self.router.route(msg.arm)  # only an arm this device drives can be handed to another
        self.member = PRIMARY
        return [IssuePairCode(arm, self._pair_ttl_s)]

    def pair_code_issued(self, code: str, arm: str, ttl_s: float) -> list[Effect]:
        """The shell stored a fresh code for `arm` of this session: show it (and its link) to the user."""
        if self.phase is not Phase.ASSIGNED:
            return []
        url = f"/?pair={code}&session={self.id}"
        return [Send(PairCode(code, self.id, arm, ttl_s, url))]

    def _pair_join(self, msg: PairJoin) -> list[Effect]:
        if self.phase is not Phase.READY or self._pairing is not None or self._gated_join is not None:
            raise ProtocolError(ErrorCode.ALREADY_JOINED, "already joined (or joining); leave first")
        if self._pair_failures >= MAX_PAIR_FAILURES:
            raise ProtocolError(
                ErrorCode.PAIR_INVALID, f"{MAX_PAIR_FAILURES} failed pairing attempts: reconnect to try again"
            )
        self._require_consent()  # a participant's second device is in the study as well
        self._pairing = ("", "", "", "")
        self._pair_device = msg.device
        return [ConsumePairCode(msg.code.upper(), msg.session)]

    def _pair_refused(self, status: str) -> list[Effect]:
        self._pairing = None
        self._pair_failures += 1
        code, reason = _PAIR_REFUSALS.get(
            status, (ErrorCode.PAIR_INVALID, "unknown or already used pairing code")
        )
        return self._error(code, reason)

    def pair_code_consumed(self, status: str, record: Mapping[str, Any] | None = None) -> list[Effect]:
        """The code's fate in Redis (`ok` with its record: user, session, task, region, arm; else
        `invalid`, `expired`, `forbidden_user`, `wrong_session`). An `ok` code is used up now."""
        if self._pairing is None or self.phase is not Phase.READY:
            return []
        if status != "ok" or record is None:
            return self._pair_refused(status)
        task, region = str(record.get("task", "")), str(record.get("region", ""))
        session, arm = str(record.get("session", "")), str(record.get("arm", ""))
        assert self.identity is not None
        if not self.identity.may_drive(task):
            self._pairing = None
            return self._error(ErrorCode.FORBIDDEN_TASK, f"your token does not allow task {task!r}")
        if task not in self._catalog() or arm not in arms_of(self._catalog()[task]):
            return self._pair_refused("ended")
        self._pairing = (task, region, session, arm)
        key = arm_key(arms_of(self._catalog()[task]), arm)
        return [JoinArm(task, region, session, arm, key)]

    def arm_joined(self, status: str, where: str = "", last_seq: int = -1) -> list[Effect]:
        """JoinArm's answer: `ok` with the session's `worker:slot` and the seq of the arm's latest
        command (-1: none), `taken` or `ended`."""
        pairing, self._pairing = self._pairing, None
        if pairing is None or not pairing[2]:
            return []
        task, region, session, arm = pairing
        if self.phase is not Phase.READY:  # left or closed meanwhile: give the arm straight back
            return [LeaveMember(session, f"arm:{arm}", self.conn_id), MembersChanged(session)]
        if status != "ok":
            return self._pair_refused(status)
        worker, _, slot = where.rpartition(":")
        info = dict(self._catalog().get(task, {}))
        self.id, self.task, self.region, self.device = session, task, region, self._pair_device
        self.worker, self.slot = worker, int(slot) if slot.isdigit() else -1
        self.phase, self.member, self.last_seq = Phase.ASSIGNED, f"arm:{arm}", -1
        self._seq_base = last_seq + SEQ_GAP if last_seq >= 0 else 0
        self.router = ArmRouter(arms_of(info), bound=arm)
        user = self.identity.user if self.identity else ""
        fields = (("arm", arm), ("user", user), ("device", self.device))
        # In this order: the first device stops driving the arm, its last command goes, then the worker
        # hears of the pairing (and takes this device's seqs from 0 without calling them stale).
        return [
            Send(Paired(session, task, region, worker, self.slot, arm, info)),
            FollowState(),
            MembersChanged(session),
            ClearCommands(session, (self.router.key_of(arm),)),
            Control("pair", fields),
        ]

    def members_changed(self, members: Mapping[str, str]) -> list[Effect]:
        """The session's members hash as read now: a first device learns which arms it still drives."""
        if self.phase is not Phase.ASSIGNED or self.router.bound is not None:
            return []
        if not self.router.set_paired(paired_arms(members)):
            return []
        return [Send(Arms(self.id, self.router.mine, sorted(self.router.paired)))]

    def member_left(self, remaining: int, session: str) -> list[Effect]:
        """This device left `session`'s members and `remaining` are still there: the last one out
        gives the slot back; otherwise the others keep driving their arms."""
        return [Release(session)] if remaining == 0 else []

    # ------------------------------------------------------------ input from the shell
    def catalog_refreshed(self) -> list[Effect]:
        """The shell re-read the catalog after a `RefreshCatalog`: answer the join that waited."""
        msg, self._pending_join = self._pending_join, None
        if msg is None or self.phase is not Phase.READY:
            return []
        try:
            return self._join(msg, refreshed=True)
        except ProtocolError as err:
            return self._error(err.code, err.reason)

    def claimed(
        self, status: str, *, worker: str = "", slot: int = -1, position: int = 0, length: int = 0
    ) -> list[Effect]:
        """Report a claim result from the registry.

        The join path and the queue promoter may claim the same session at once; the registry
        answers both with the same slot, so a second answer is no news. Only a session that left
        while its claim was in flight gets the claim undone.
        """
        if self.phase in (Phase.READY, Phase.CLOSED):
            return [UndoClaim()] if self.task else []
        if self.phase is not Phase.QUEUED:
            return []
        if status == "assigned":
            self.phase, self.worker, self.slot = Phase.ASSIGNED, worker, slot
            self.last_seq = -1
            info = dict(self._catalog().get(self.task, {}))
            self.router = ArmRouter(arms_of(info))
            assigned = Assigned(self.id, self.task, self.region, worker, slot, info)
            return [Assignment(self.task, self.region), Send(assigned)]
        return [Send(Queued(self.id, self.task, self.region, position, length))]

    def lost(self, reason: str) -> list[Effect]:
        """The worker holding our slot is gone: tell the client and re-home ahead of the queue (a
        paired device is unpaired instead: it pairs again once the first device is re-homed)."""
        if self.phase is not Phase.ASSIGNED:
            return []
        if self.router.bound is not None:
            effects = self.leave()
            return [*effects, Send(Released(self.id, reason, rehoming=False))]
        self.phase, self.worker, self.slot = Phase.QUEUED, "", -1
        return [
            *self._stop_video(),  # the client offers again once re-assigned
            Send(Released(self.id, reason, rehoming=True)),
            ClaimSlot(self.task, self.region, self.device, front=True),
        ]

    def join_refused(self, code: str, reason: str) -> list[Effect]:
        """The shell refused the join (e.g. the user's session limit): back to READY, with the reason."""
        if self.phase is not Phase.QUEUED:
            return []
        self.phase = Phase.READY
        return self._error(code, reason)

    def terminate(self, code: str, reason: str) -> list[Effect]:
        """End the session from the server side (token revoked, gateway shutting down)."""
        if self.phase is Phase.CLOSED:
            return []
        return (
            self._error(code, reason)
            if code in ErrorCode.FATAL
            else [Send(Shutdown(self.id, reason)), *self._close(1001, reason)]
        )

    def draining(self, reason: str, grace_s: float) -> list[Effect]:
        """The gateway is draining: reconnect elsewhere within `grace_s` (the session still runs)."""
        if self.phase is Phase.CLOSED:
            return []
        return [Send(Shutdown(self.id, reason, reconnect=True, grace_s=grace_s))]

    def redis_unavailable(self) -> list[Effect]:
        """The shell could not carry out this session's last effects; housekeeping retries them."""
        return self._error(
            ErrorCode.UNAVAILABLE, "the platform is briefly unavailable; your session resumes when it is back"
        )

    # ------------------------------------------------------------ video (signaling answers)
    def video_answered(self, sdp: str) -> list[Effect]:
        """The media service answered our offer (the answer names only this session's video)."""
        return [Send(RtcAnswer(sdp))]

    def video_failed(self, reason: str) -> list[Effect]:
        return self._error(ErrorCode.UNAVAILABLE, f"video: {reason}"[:200])

    def video_unavailable(self) -> list[Effect]:
        """This gateway runs without a media service (aiortc not installed)."""
        return self._error(ErrorCode.UNAVAILABLE, "this gateway has no video")

    def frame_clock(self, rtp: int, tick: int, rtp_per_tick: int) -> list[Effect]:
        return [Send(FrameClock(rtp, tick, rtp_per_tick))]

    def leave(self) -> list[Effect]:
        self._gated_join = None
        if self.phase not in (Phase.QUEUED, Phase.ASSIGNED):
            return []
        if self.member and self.phase is Phase.ASSIGNED:
            return self._leave_shared()
        self.phase, self.worker, self.slot = Phase.READY, "", -1
        return [Release(), *self._stop_video()]

    def _leave_shared(self) -> list[Effect]:
        """Leave a session that has members: unpair this device's arms (recorded in the episode) and
        leave the members; the slot goes only when this was the last member (`member_left`)."""
        session, target = self.id, (self.worker, self.slot, self.id)
        unpairs: list[Effect] = [Control("unpair", (("arm", a),), target) for a in self.router.mine]
        holder = self.conn_id if self.member != PRIMARY else PRIMARY_HOLDER
        if self.router.mine:  # its last commands go first: no stale seq of this device outlives it
            unpairs.insert(0, ClearCommands(session, self.router.keys_of(self.router.mine)))
        effects = [
            *self._stop_video(),
            *unpairs,
            LeaveMember(session, self.member, holder),
            MembersChanged(session),
        ]
        self.phase, self.worker, self.slot, self.member = Phase.READY, "", -1, ""
        self.router, self._seq_base = ArmRouter(), 0
        if self.id == self.conn_id or self.id.startswith(f"{self.conn_id}."):  # the first device
            self._rejoins += 1  # its next join is a new session: the old one lives on with the others
            self.id = f"{self.conn_id}.{self._rejoins}"
        else:
            self.id = self.conn_id
        return effects

    def _close(self, code: int, reason: str) -> list[Effect]:
        effects = self.leave()
        self.phase = Phase.CLOSED
        return [*effects, Close(code, reason)]

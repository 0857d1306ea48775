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
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from enum import StrEnum
from typing import Any

import msgspec

from gateway.auth import Identity
from gateway.effects import (
    Assignment,
    ClaimSlot,
    Close,
    Control,
    Effect,
    LoadProfile,
    LoadProgress,
    RefreshCatalog,
    Release,
    ReportLatency,
    Send,
    StartVideo,
    StopVideo,
    StoreCommand,
    StoreSurvey,
    TokenBucket,
    UndoClaim,
)
from gateway.gating import Policy, Profile
from gateway.onboarding import progress
from protocol.messages import (
    DEVICES,
    MAX_MESSAGE_BYTES,
    PROTOCOL_VERSION,
    Assigned,
    ClientLimits,
    Cmd,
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
from protocol.study import Assignment as StudyAssignment
from protocol.study import Study, plan
from protocol.survey import TLX_PAIRS, TLX_SUBSCALES, SurveyError, SurveyRecord, validate

COMMAND_RATE_HZ = 20.0
RATE_LIMIT_FACTOR = 2.0  # commands beyond 2x the control rate are dropped
READ_RATE_HZ, READ_BURST = 2.0, 10.0  # progress and survey messages: a page needs a few, not a stream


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
    ) -> None:
        """`catalog`: task -> task_info; `pools`: task -> the regions a worker serves it in (None:
        regions are not checked). Both are the shell's latest copy from Redis. `study` and its
        `assignments` (protocol/study.py): the gateway's study mode, None without one."""
        self.id = session_id
        self._authenticate = authenticate
        self._catalog = catalog
        self._pools = pools
        self._pending_join: Join | None = None  # a join that missed the catalog, waiting for a refresh
        self._gating = gating or Policy()
        self._gated_join: Join | None = None  # a join waiting for the user's profile (`profile_loaded`)
        self._study = study
        self._assignments = assignments or {}
        self._surveys_due: set[tuple[str, str, str]] = set()  # (block, device, questionnaire) of the plan
        self.phase = Phase.NEW
        self.identity: Identity | None = None
        self.task = self.region = self.device = ""
        self.worker, self.slot = "", -1
        self.gripper_closed = False
        self.last_command: SessionCommand | None = None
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

    def _error(self, code: str, reason: str) -> list[Effect]:
        self.errors[code] = self.errors.get(code, 0) + 1
        effects: list[Effect] = [Send(error(code, reason))]
        if code in ErrorCode.FATAL:
            effects += self._close(4001, reason)
        return effects

    def _handle(self, msg: Any, now_ms: float) -> list[Effect]:
        if isinstance(msg, Hello):
            return self._hello(msg, now_ms)
        if self.phase is Phase.NEW:
            raise ProtocolError(ErrorCode.NOT_AUTHENTICATED, "send 'hello' with your token first")
        if isinstance(msg, Estop):  # ahead of everything else: no expiry check, no rate limit, no queue
            if self.phase is not Phase.ASSIGNED:
                raise ProtocolError(ErrorCode.NOT_ASSIGNED, "no arm to stop: this session holds no slot")
            return [Control("estop")]
        if self.identity and self.identity.expires is not None and self.identity.expires * 1000 <= now_ms:
            raise ProtocolError(ErrorCode.AUTH_EXPIRED, "token expired during the session")
        if isinstance(msg, Ping):
            return [Send(Pong(msg.t, now_ms))]
        if isinstance(msg, Join):
            return self._join(msg)
        if isinstance(msg, Leave):
            return [*self.leave(), Send(Left(self.id))]
        if isinstance(msg, Survey | ProgressRequest) and not self._reads.allow(now_ms / 1000.0):
            raise ProtocolError(
                ErrorCode.RATE_LIMITED, f"at most {READ_RATE_HZ:g} progress/survey messages per second"
            )
        if isinstance(msg, Survey):  # in any phase after hello: between blocks the user holds no slot
            return self._survey(msg, now_ms)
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
            self.gripper_closed = msg.closed
            return [StoreCommand(self._with_gripper(now_ms))]
        if isinstance(msg, Reset):
            return [Control("reset")]
        if isinstance(msg, Discard):
            return [Control("discard")]
        if isinstance(msg, RtcOffer):
            return self._rtc_offer(msg)
        if isinstance(msg, RtcClose):
            return self._stop_video()
        if isinstance(msg, Latency):
            return [ReportLatency(self.task, self.region, msg.rtt_ms, msg.frame_ms)]
        if isinstance(msg, End):
            verdict = "" if msg.success is None else str(int(msg.success))
            return [Control("end", (("operator_success", verdict),))]
        if isinstance(msg, View):
            return self._view(msg)
        raise ProtocolError(ErrorCode.UNKNOWN_TYPE, f"unhandled message {type(msg).__name__}")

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

    def _study_plan(self) -> list[Effect]:
        """An enrolled participant of the gateway's study gets their plan right after `welcome`."""
        assert self.identity is not None
        study, who = self._study, self._assignments.get(self.identity.user)
        if study is None or who is None:
            return []
        mine = plan(study, who)
        self._surveys_due = {(s.block, s.device, s.questionnaire) for s in mine if s.phase == "survey"}
        steps = [StudyStep(**msgspec.structs.asdict(s)) for s in mine]
        pairs = [list(p) for p in TLX_PAIRS] if study.tlx_pairs else []
        msg = StudyPlan(
            study.name, who.participant, who.condition, list(who.devices), steps, study.consent,
            list(TLX_SUBSCALES), pairs, study.likert.scale, dict(study.likert.items),
        )  # fmt: skip
        return [Send(msg)]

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
        if self.phase in (Phase.QUEUED, Phase.ASSIGNED):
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
        if msg.seq <= self.last_seq:
            return []  # stale or duplicate: latest-value semantics keep only newer commands
        self.last_seq = msg.seq
        self.last_command = SessionCommand(
            seq=msg.seq,
            t_sent=msg.t,
            t_recv=now_ms,
            mode=msg.mode,
            pose=msg.pose,
            engaged=msg.engaged,
            twist=msg.twist,
            gripper_closed=self.gripper_closed,
        )
        return [StoreCommand(self.last_command)]

    def _rtc_offer(self, msg: RtcOffer) -> list[Effect]:
        """A new offer replaces any earlier peer connection; the video is always this session's own."""
        effects = self._stop_video()
        self.video = True
        # The media shell asks the worker for an IDR once the track starts reading (not before:
        # a keyframe published while DTLS is still connecting would be missed).
        effects.append(StartVideo(msg.sdp, self.id, self.task, self.region, self.worker, self.slot))
        return effects

    def _stop_video(self) -> list[Effect]:
        if not self.video:
            return []
        self.video = False
        return [StopVideo(self.id)]

    def _with_gripper(self, now_ms: float) -> SessionCommand:
        """The last command with the new gripper state (a gripper change alone holds the arm still)."""
        last = self.last_command or SessionCommand(
            seq=max(self.last_seq, 0), t_sent=now_ms, t_recv=now_ms, mode="twist"
        )
        self.last_command = msgspec.structs.replace(last, gripper_closed=self.gripper_closed)
        return self.last_command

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
            self.last_command = None
            info = dict(self._catalog().get(self.task, {}))
            assigned = Assigned(self.id, self.task, self.region, worker, slot, info)
            return [Assignment(self.task, self.region), Send(assigned)]
        return [Send(Queued(self.id, self.task, self.region, position, length))]

    def lost(self, reason: str) -> list[Effect]:
        """The worker holding our slot is gone: tell the client and re-home ahead of the queue."""
        if self.phase is not Phase.ASSIGNED:
            return []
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
        self.phase, self.worker, self.slot = Phase.READY, "", -1
        return [Release(), *self._stop_video()]

    def _close(self, code: int, reason: str) -> list[Effect]:
        effects = self.leave()
        self.phase = Phase.CLOSED
        return [*effects, Close(code, reason)]

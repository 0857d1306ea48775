"""Client wire messages (JSON over WebSocket) and their validation.

Parsing is pure: bytes in, a typed message or a `ProtocolError` out, so the gateway can answer every
bad message with a typed error and keep the connection. Bounds on every number keep NaN, inf and
absurd values out of the simulator (NaN fails every bound check). See docs/protocol.md.
"""

from __future__ import annotations

import re
from typing import Annotated, Any, Literal, get_args

import msgspec
from msgspec import UNSET, Meta, Struct, UnsetType

PROTOCOL_VERSION = 1
MAX_MESSAGE_BYTES = 4096
MAX_SDP_BYTES = 16384  # a browser's offer (every codec, ICE candidates) does not fit MAX_MESSAGE_BYTES
MAX_OFFER_MESSAGE_BYTES = MAX_SDP_BYTES + 1024  # only `rtc_offer` may be this large
NAME_PATTERN = r"^[a-z0-9][a-z0-9_-]{0,31}$"
_NAME_RE = re.compile(NAME_PATTERN)

# Bounds: a device pose is in metres around its own origin; velocities in m/s and rad/s.
Coord = Annotated[float, Meta(ge=-10.0, le=10.0)]
QuatComponent = Annotated[float, Meta(ge=-1.0001, le=1.0001)]
Speed = Annotated[float, Meta(ge=-5.0, le=5.0)]
Name = Annotated[str, Meta(pattern=NAME_PATTERN)]
Timestamp = Annotated[float, Meta(ge=0.0, le=1e13)]  # ms since the Unix epoch
Seq = Annotated[int, Meta(ge=0, le=2**53)]
CameraName = Annotated[str, Meta(pattern=r"^[A-Za-z0-9_.-]{1,32}$")]
MAX_TILED_CAMERAS = 3  # side by side in one picture: more would make each too small to drive by
FrameTick = Annotated[int, Meta(ge=-1, le=2**53)]

DEVICES = ("keyboard", "gamepad", "spacemouse", "phone", "vr", "script", "policy")
Device = Literal["keyboard", "gamepad", "spacemouse", "phone", "vr", "script", "policy"]


class ErrorCode:
    """Typed error codes sent in `error` messages. Only auth errors are fatal."""

    BAD_JSON = "bad_json"
    UNKNOWN_TYPE = "unknown_type"
    INVALID = "invalid_message"
    TOO_LARGE = "too_large"
    NOT_AUTHENTICATED = "not_authenticated"
    AUTH_INVALID = "auth_invalid"
    AUTH_EXPIRED = "auth_expired"
    FORBIDDEN_TASK = "forbidden_task"
    UNKNOWN_TASK = "unknown_task"
    UNKNOWN_REGION = "unknown_region"
    NOT_JOINED = "not_joined"
    ALREADY_JOINED = "already_joined"
    NOT_ASSIGNED = "not_assigned"
    RATE_LIMITED = "rate_limited"
    UNAVAILABLE = "unavailable"
    AUTH_REVOKED = "auth_revoked"
    TOO_MANY_SESSIONS = "too_many_sessions"
    NOT_QUALIFIED = "not_qualified"  # the task is gated on curriculum scores the user lacks
    UNKNOWN_ARM = "unknown_arm"  # a `cmd`/`gripper` names an arm not in task_info.arms (dropped)
    NOT_YOUR_ARM = "not_your_arm"  # another device of the session drives that arm (dropped)
    INVALID_SURVEY = "invalid_survey"  # questionnaire answers that do not fit it (nothing was stored)
    CONSENT_REQUIRED = "consent_required"  # a study participant joins before agreeing to the consent text
    PAIR_INVALID = "pair_invalid"  # a pairing code that is unknown, used, expired, or cannot be served
    PAIR_FORBIDDEN = "pair_forbidden"  # a pairing code of another user, or for another session

    FATAL = frozenset({NOT_AUTHENTICATED, AUTH_INVALID, AUTH_EXPIRED, AUTH_REVOKED})


class ProtocolError(Exception):
    def __init__(self, code: str, reason: str) -> None:
        super().__init__(f"{code}: {reason}")
        self.code = code
        self.reason = reason

    @property
    def fatal(self) -> bool:
        return self.code in ErrorCode.FATAL


# ---------------------------------------------------------------- client -> gateway
# Encoding one (the load generator, tests) leaves out fields at their defaults, as clients do.


class Pose(Struct, frozen=True):
    p: Annotated[list[Coord], Meta(min_length=3, max_length=3)]
    q: Annotated[list[QuatComponent], Meta(min_length=4, max_length=4)]  # w, x, y, z


class Twist(Struct, frozen=True):
    v: Annotated[list[Speed], Meta(min_length=3, max_length=3)]  # m/s
    w: Annotated[list[Speed], Meta(min_length=3, max_length=3)]  # rad/s


class Hello(Struct, frozen=True, tag="hello", omit_defaults=True):
    token: str | None = None
    client: Annotated[str, Meta(max_length=64)] = ""


class Join(Struct, frozen=True, tag="join", omit_defaults=True):
    task: Name
    region: Name = "local"
    device: Device = "keyboard"


class Cmd(Struct, frozen=True, tag="cmd", omit_defaults=True):
    seq: Seq
    t: Timestamp
    mode: Literal["pose", "twist"]
    pose: Pose | None = None
    engaged: bool = False
    twist: Twist | None = None
    # Which arm of a multi-arm task (task_info.arms); None: the connection's own arm (a paired
    # device's bound arm, otherwise the task's first). Last and omitted at None: single-arm bytes
    # are unchanged.
    arm: Name | None = None
    # The worker tick of the newest video frame the operator saw (-1: none yet); absent from clients
    # that show no video. A robot station holds the arm when that frame is stale (docs/robot.md).
    frame: FrameTick | None = None


class Gripper(Struct, frozen=True, tag="gripper", omit_defaults=True):
    closed: bool
    arm: Name | None = None  # as `Cmd.arm`


class Reset(Struct, frozen=True, tag="reset", omit_defaults=True):
    pass


class Discard(Struct, frozen=True, tag="discard"):
    """Abandon the episode without saving it (the operator's "throw this away"); a new one starts."""


class End(Struct, frozen=True, tag="end", omit_defaults=True):
    success: bool | None = None  # the operator's own verdict, recorded beside the task's check


class Leave(Struct, frozen=True, tag="leave", omit_defaults=True):
    pass


class Estop(Struct, frozen=True, tag="estop"):
    """Stop the arm now: handled ahead of every other message; `reset` is the way back."""

    pass


class Ping(Struct, frozen=True, tag="ping", omit_defaults=True):
    t: Timestamp


class RtcOffer(Struct, frozen=True, tag="rtc_offer", omit_defaults=True):
    """WebRTC signaling: the browser's SDP offer for its own session's video (receive-only)."""

    sdp: Annotated[str, Meta(min_length=1, max_length=MAX_SDP_BYTES)]


class RtcClose(Struct, frozen=True, tag="rtc_close", omit_defaults=True):
    pass


class View(Struct, frozen=True, tag="view"):
    """Which of the task's cameras the session's video shows: one (switch) or several side by side
    (tiled, in this order). The worker renders and encodes that layout from its next frame (an IDR)."""

    cameras: Annotated[list[CameraName], Meta(min_length=1, max_length=MAX_TILED_CAMERAS)]


LatencyMs = Annotated[float, Meta(ge=0.0, le=60_000.0)]


class Latency(Struct, frozen=True, tag="latency", omit_defaults=True):
    """A client's own latency measurements (medians over its report period), for the metrics."""

    rtt_ms: LatencyMs | None = None  # command sent -> state with its seq received
    frame_ms: LatencyMs | None = None  # command sent -> first frame showing its seq displayed


class Survey(Struct, frozen=True, tag="survey", omit_defaults=True):
    """A questionnaire's answers after a block of the study (protocol/survey.py checks them against
    the questionnaire; the gateway stores them and answers `survey_saved`)."""

    kind: Literal["nasa_tlx", "likert"]
    study: Name
    block: Name
    device: Device
    ratings: Annotated[dict[str, float], Meta(max_length=16)] = {}  # nasa_tlx: subscale -> 0..100
    pairs: Annotated[list[str], Meta(max_length=15)] = []  # nasa_tlx: the chosen subscale of each pair
    answers: Annotated[dict[str, int], Meta(max_length=64)] = {}  # likert: item -> 1..scale


class Consent(Struct, frozen=True, tag="consent", omit_defaults=True):
    """A study participant agrees to the study's consent text (the gateway stores it with the user and
    answers `consent_saved`; until then it refuses their joins with `consent_required`)."""

    study: Name


class ProgressRequest(Struct, frozen=True, tag="progress", omit_defaults=True):
    """Ask for the onboarding progress with a device (answered by a `progress` message)."""

    device: Device = "keyboard"


PairCodeText = Annotated[str, Meta(pattern=r"^[0-9A-Za-z]{4,16}$")]


class PairRequest(Struct, frozen=True, tag="pair_request", omit_defaults=True):
    """An assigned device asks for a pairing code: a second device of the same user joins as `arm`."""

    arm: Name


class PairJoin(Struct, frozen=True, tag="pair_join", omit_defaults=True):
    """Join an assigned session as one of its arms with a pairing code (instead of `join`).

    `session`, when given, must be the session the code was issued for (a QR link carries both)."""

    code: PairCodeText
    session: Annotated[str, Meta(max_length=64)] | None = None
    device: Device = "phone"


ClientMessage = (
    Hello
    | Join
    | Cmd
    | Gripper
    | Reset
    | Discard
    | End
    | Leave
    | Ping
    | RtcOffer
    | RtcClose
    | Latency
    | Estop
    | PairRequest
    | PairJoin
    | View
    | Survey
    | Consent
    | ProgressRequest
)
CLIENT_TYPES: dict[str, type[Struct]] = {
    cls.__struct_config__.tag: cls
    for cls in get_args(ClientMessage)
}
_OFFER_PREFIX = re.compile(rb'^\s*\{\s*"type"\s*:\s*"rtc_offer"')


def _check_unit_quaternion(q: list[float]) -> None:
    w, x, y, z = q  # four: the schema says so (every pose command passes here: no generator)
    norm2 = w * w + x * x + y * y + z * z
    if not 0.98 <= norm2 <= 1.02:
        raise ProtocolError(
            ErrorCode.INVALID, f"pose.q must be a unit quaternion (w,x,y,z): |q|^2={norm2:.3g}"
        )


_client_decoder = msgspec.json.Decoder(ClientMessage)  # one pass to the struct, straight from JSON


def parse_client_message(raw: str | bytes) -> ClientMessage:
    """Decode and validate one client message, raising ProtocolError with a readable reason.

    A message within the size limit first goes through one typed decode (JSON to the tagged struct
    in C, no dict in between: the gateway parses every command; docs/benchmarks.md has the gain). Anything it
    refuses (bad JSON, an unknown or repeated `type`, a bad field) takes the two-step path below,
    which says what is wrong; so both paths accept and refuse the same messages."""
    size = len(raw) if isinstance(raw, bytes) or raw.isascii() else len(raw.encode())  # bytes, not chars
    if size <= MAX_MESSAGE_BYTES:
        try:
            fast = _client_decoder.decode(raw)
        except (msgspec.DecodeError, RecursionError):  # ValidationError is a DecodeError
            pass
        else:
            return _checked(fast)
    if size > MAX_MESSAGE_BYTES:
        # Only an offer may be larger, and it must say so first: no big message is parsed to find out.
        data = raw.encode() if isinstance(raw, str) else raw
        limit = MAX_OFFER_MESSAGE_BYTES if _OFFER_PREFIX.match(data) else MAX_MESSAGE_BYTES
        if size > limit:
            raise ProtocolError(ErrorCode.TOO_LARGE, f"message of {size} bytes exceeds {limit}")
    try:
        obj: Any = msgspec.json.decode(raw)
    except msgspec.DecodeError as exc:
        raise ProtocolError(ErrorCode.BAD_JSON, f"not valid JSON: {exc}") from None
    except RecursionError:  # found by the fuzz test: deep nesting must not take the connection down
        raise ProtocolError(ErrorCode.BAD_JSON, "JSON nested too deeply") from None
    if not isinstance(obj, dict):
        raise ProtocolError(ErrorCode.INVALID, "a message must be a JSON object with a 'type' field")
    kind = obj.get("type")
    if size > MAX_MESSAGE_BYTES and kind != "rtc_offer":  # e.g. a second "type" key
        raise ProtocolError(ErrorCode.TOO_LARGE, f"message of {size} bytes exceeds {MAX_MESSAGE_BYTES}")
    cls = CLIENT_TYPES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        known = ", ".join(sorted(CLIENT_TYPES))
        raise ProtocolError(ErrorCode.UNKNOWN_TYPE, f"unknown message type {kind!r}; expected one of {known}")
    try:
        msg = msgspec.convert(obj, cls)
    except msgspec.ValidationError as exc:
        raise ProtocolError(ErrorCode.INVALID, f"invalid {kind!r} message: {exc}") from None
    return _checked(msg)  # type: ignore[arg-type]


def _checked(msg: ClientMessage) -> ClientMessage:
    """The checks a schema cannot state: a command carries the field of its mode; q is a unit; a
    view names each camera once."""
    if isinstance(msg, Cmd):
        if msg.mode == "pose":
            if msg.pose is None:
                raise ProtocolError(ErrorCode.INVALID, "a 'pose' command needs a 'pose' field {p, q}")
            _check_unit_quaternion(msg.pose.q)
        elif msg.twist is None:
            raise ProtocolError(ErrorCode.INVALID, "a 'twist' command needs a 'twist' field {v, w}")
    elif isinstance(msg, View) and len(set(msg.cameras)) != len(msg.cameras):
        raise ProtocolError(ErrorCode.INVALID, f"'view' names a camera twice: {msg.cameras}")
    return msg


def valid_name(name: str) -> bool:
    return bool(_NAME_RE.match(name))


# ---------------------------------------------------------------- gateway -> worker (via Redis)


class SessionCommand(Struct, frozen=True):
    """The latest command of one session as the worker reads it (latest-value key in Redis).

    The gateway writes it after validation; `t_recv` is the gateway's receive time (ms, Unix
    epoch) that the twist dead-man timeout and the latency metrics are measured against.
    """

    seq: int
    t_sent: float
    t_recv: float
    mode: Literal["pose", "twist"]
    pose: Pose | None = None
    engaged: bool = False
    twist: Twist | None = None
    gripper_closed: bool = False
    frame: int | None = None  # the client's newest displayed frame's tick (Cmd.frame), None: not reported


session_command_encoder = msgspec.json.Encoder()
session_command_decoder = msgspec.json.Decoder(SessionCommand)


# ---------------------------------------------------------------- gateway -> client
# Every message the gateway itself sends (state and episode_end come from the worker, below).


class ClientLimits(Struct, frozen=True):
    max_message_bytes: int
    command_rate_hz: float


class Welcome(Struct, frozen=True, tag="welcome"):
    user: str
    session: str
    tasks: list[str]
    protocol: int
    devices: list[str]
    limits: ClientLimits
    regions: dict[str, list[str]] = {}  # task -> the regions a worker serves it in (cobalt:pools)


class Pong(Struct, frozen=True, tag="pong"):
    t: float
    server_t: float


class Assigned(Struct, frozen=True, tag="assigned"):
    session: str
    task: str
    region: str
    worker: str
    slot: int
    task_info: dict[str, Any]


class Queued(Struct, frozen=True, tag="queued"):
    session: str
    task: str
    region: str
    position: int
    length: int


class Released(Struct, frozen=True, tag="released"):
    """The worker holding the slot is gone; with `rehoming` the session is queued ahead of others."""

    session: str
    reason: str
    rehoming: bool


class Left(Struct, frozen=True, tag="left"):
    session: str


class Shutdown(Struct, frozen=True, tag="shutdown"):
    """The gateway is going away: reconnect (to the next one) and join again within `grace_s`."""

    session: str
    reason: str
    reconnect: bool = True
    grace_s: float = 0.0


class Error(Struct, frozen=True, tag="error"):
    code: str
    reason: str
    fatal: bool


class RtcAnswer(Struct, frozen=True, tag="rtc_answer"):
    sdp: str


class FrameClock(Struct, frozen=True, tag="frame_clock"):
    """Maps the video's RTP timestamps to ticks, so the client can tell which state a frame shows."""

    rtp: int
    tick: int
    rtp_per_tick: int


class StudyStep(Struct, frozen=True, omit_defaults=True):
    block: str
    phase: str  # pre | training | post | task | survey
    device: str
    task: str = ""
    repetitions: int = 0
    questionnaire: str = ""


class StudyPlan(Struct, frozen=True, tag="study"):
    """Sent after `welcome` to a participant of the gateway's study: what to do, in order."""

    study: str
    participant: str
    condition: str
    devices: list[str]
    steps: list[StudyStep]
    consent: str
    tlx_subscales: list[str]
    tlx_pairs: list[list[str]]  # empty: the study asks no pairwise comparisons (raw TLX)
    likert_scale: int
    likert_items: dict[str, str]
    consented: bool = False  # the participant agreed to `consent` before (stored with the user)


class ConsentSaved(Struct, frozen=True, tag="consent_saved"):
    """The participant's consent is stored with the user: their joins are admitted from now on."""

    study: str


class SurveySaved(Struct, frozen=True, tag="survey_saved"):
    """The answers are stored (durably, with the user); the client may drop its copy."""

    kind: str
    study: str
    block: str
    device: str
    score: float  # nasa_tlx: the (weighted) TLX; likert: the mean answer


class CurriculumStep(Struct, frozen=True):
    task: str
    stage: str  # calibration | evaluation
    kind: str  # position | rotation | pose | trace
    best: float | None  # best score with this device; None: never attempted
    attempts: int
    time_limit_s: float | None


class Need(Struct, frozen=True):
    task: str  # the evaluation task
    min_score: float
    best: float | None
    met: bool
    any_device: bool


class GatedTask(Struct, frozen=True):
    task: str
    unlocked: bool  # every requirement met with this device (a task without any is unlocked)
    needs: list[Need]


class Progress(Struct, frozen=True, tag="progress"):
    """The operator's onboarding progress with one device (gateway/onboarding.py)."""

    device: str
    curriculum: list[CurriculumStep]  # calibration first, then evaluation
    tasks: list[GatedTask]  # every other task, with what unlocks it
    next: str  # the task to join next ("" when everything is unlocked)
    next_reason: str


class PairCode(Struct, frozen=True, tag="pair_code"):
    """A pairing code for `arm` of `session`: single-use, valid `expires_s` seconds, only for the same
    user. `url` is relative to the gateway's web client (the client shows it as a link and a QR code)."""

    code: str
    session: str
    arm: str
    expires_s: float
    url: str


class Paired(Struct, frozen=True, tag="paired"):
    """A `pair_join` succeeded: this connection now drives `arm` of the assigned `session`."""

    session: str
    task: str
    region: str
    worker: str
    slot: int
    arm: str
    task_info: dict[str, Any]


class Arms(Struct, frozen=True, tag="arms"):
    """Which arms this device drives (`mine`) and which paired devices drive (`paired`); sent on change."""

    session: str
    mine: list[str]
    paired: list[str]


ServerMessage = (
    Welcome
    | Pong
    | Assigned
    | Queued
    | Released
    | Left
    | Shutdown
    | Error
    | RtcAnswer
    | FrameClock
    | PairCode
    | Paired
    | Arms
    | StudyPlan
    | SurveySaved
    | ConsentSaved
    | Progress
)
server_message_encoder = msgspec.json.Encoder()


def error(code: str, reason: str) -> Error:
    return Error(code, reason, code in ErrorCode.FATAL)


def error_message(code: str, reason: str) -> dict[str, Any]:
    return msgspec.to_builtins(error(code, reason))  # type: ignore[no-any-return]


# ---------------------------------------------------------------- worker -> client (state stream)


class EePose(Struct, frozen=True):
    p: list[float]  # world, m (rounded to 10 µm)
    q: list[float]  # w, x, y, z


class StateObs(Struct, frozen=True):
    """What a client sees of the task's objects: pos (3) + quat wxyz (4) per body of
    `task_info.objects`, in that order (the dataset's `obs/object`)."""

    object: list[float]


class ArmState(Struct, frozen=True):
    """One arm of a multi-arm task in a `State`: its TCP, gripper opening, cut-off and clamp."""

    ee: EePose
    gripper: float  # opening, 0 closed .. 1 open
    cutoff: bool
    clamped: bool


class State(Struct, frozen=True, tag="state", tag_field="type"):
    """One applied tick of one slot, as the worker appends it to the session's state stream.

    The gateway relays the encoded bytes untouched; `seq` and the three times let every client
    measure its own end-to-end latency.
    """

    session: str
    worker: str
    tick: int
    seq: int  # last applied command's seq (-1: none yet)
    t_sent: float  # that command's client send time, ms
    t_recv: float  # its gateway receive time, ms
    t_applied: float  # when the worker applied it, ms
    ee: EePose
    gripper: float  # opening, 0 closed .. 1 open
    success: bool
    cutoff: bool
    clamped: bool
    episode: int
    step: int
    stage: int = 0  # sub-goals of the task reached this episode (latched, in order)
    obs: StateObs | None = None  # the task's low-dimensional object observation
    # Every arm of a multi-arm task by name (task_info.arms); ee/gripper/cutoff/clamped above stay
    # the first arm's, so a single-arm client still works. Unset for one arm: the key is left out,
    # so single-arm state bytes are unchanged (falsy like None; None is accepted on decode too).
    arms: dict[str, ArmState] | UnsetType | None = UNSET


class RobotFault(Struct, frozen=True, omit_defaults=True):
    """A driver fault a robot station latched (libfranka's reflex, user stop, lost connection, ...),
    shown to the operator until `reset` recovers the arm (docs/robot.md)."""

    mode: str  # libfranka's robot mode when it latched (reflex, user_stopped, ...)
    errors: list[str]  # libfranka's error names, e.g. cartesian_reflex
    message: str  # the driver's message (at most 300 characters)
    recover: str  # the recovery action: "send reset"
    recovery_failed: bool = False  # a reset's recovery did not take within 1 s (sent only when true)


class RobotReport(Struct, frozen=True):
    """The arm's own view in a robot station's state: its mode and clock, joints, the commanded pose."""

    mode: str  # libfranka's robot mode: idle, move, reflex, ...
    time: float  # the robot's own clock, s
    q: list[float]  # joint positions, rad
    target: EePose  # the pose the worker commanded, robot base frame


class RobotState(State, frozen=True, tag="state", tag_field="type"):
    """A robot station's `state`: every field of `State` first and unchanged (a simulation client
    reads it as one), then what the stricter safety adds (docs/robot.md, "What the operator sees").
    A simulation worker's states stay `State`, so their bytes do not change."""

    hold: str | None = None  # the gate holding the arm (worker.robot.core.Hold), None: in control
    estop: bool = False  # stopped by the operator's estop until `reset`
    fault: RobotFault | None = None
    recover: str | None = None  # "send reset" while the estop or a fault holds the arm
    robot: RobotReport | None = None


class EpisodeEnd(Struct, frozen=True, tag="episode_end", tag_field="type"):
    """How an episode scored, appended to the state stream once its demo is stored, or dropped
    (`kept` false, `demo` null: discarded, or ended idle; dataset/keep.py)."""

    session: str
    episode: int
    demo: str | None
    reason: str
    success: bool  # the simulator's check
    kept: bool = True
    operator_success: bool | None = None  # the operator's verdict, when the episode ended with one
    metrics: dict[str, float] = {}
    # why it is not a demo now: "recording_failed: <the disk's error>" (not recorded past that point)
    # or "recording_pending: <why>" (recorded; the demo store takes it at a later sweep)
    error: str | None = None


state_encoder = msgspec.json.Encoder()

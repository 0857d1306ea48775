"""The session core in study mode: the plan after `welcome`, questionnaires validated and stored."""

from __future__ import annotations

import json

from gateway.auth import TokenVerifier
from gateway.effects import ClaimSlot, LoadConsent, Send, StoreConsent, StoreSurvey
from gateway.session import Phase, Session
from protocol.messages import ConsentSaved, ErrorCode, StudyPlan, SurveySaved
from protocol.study import assign, parse_study
from protocol.survey import TLX_SUBSCALES

STUDY = parse_study(
    {
        "study": {
            "name": "pilot",
            "devices": ["keyboard", "gamepad"],
            "participants": ["alice", "bob"],
            "eval_tasks": ["eval_pose"],
            "repetitions": 2,
            "consent": "You agree.",
            "tlx_pairs": True,
        },
        "conditions": {"curriculum": {"training": ["calib_pose"]}, "control": {}},
        "likert": {"scale": 5, "items": {"easy": "It was easy."}},
    }
)


def session(user: str = "alice", study: bool = True, consented: bool = False) -> tuple[Session, list]:
    """A session after hello; for an enrolled participant also after the shell read their consent."""
    from gateway.auth import create_token

    s = Session(
        "sid", TokenVerifier("s" * 32, False).verify, lambda: {"eval_pose": {}},
        study=STUDY if study else None, assignments=assign(STUDY) if study else None,
    )  # fmt: skip
    token = create_token("s" * 32, user, ["*"], 3600, 1000.0)
    effects = s.receive(json.dumps({"type": "hello", "token": token}), 1_000_000.0)
    loads = [e for e in effects if isinstance(e, LoadConsent)]
    if loads:
        assert loads == [LoadConsent(user, "pilot")]
        effects = [e for e in effects if not isinstance(e, LoadConsent)] + s.consent_loaded(consented)
    return s, effects


DEV1, DEV2 = assign(STUDY)["alice"].devices  # alice's device order: b1 with DEV1, b2 with DEV2


def tlx_msg(**over: object) -> str:
    msg = {"type": "survey", "kind": "nasa_tlx", "study": "pilot", "block": "b1", "device": DEV1,
           "ratings": dict.fromkeys(TLX_SUBSCALES, 40)}  # fmt: skip
    msg.update(over)
    return json.dumps(msg)


def errors(effects: list) -> list[tuple[str, str]]:
    return [(e.msg.code, e.msg.reason) for e in effects if isinstance(e, Send) and e.error_code]


def test_an_enrolled_participant_gets_the_plan_after_welcome() -> None:
    _, effects = session("alice")
    kinds = [type(e.msg).__name__ for e in effects if isinstance(e, Send)]
    assert kinds == ["Welcome", "StudyPlan"]
    plan = effects[1].msg
    assert isinstance(plan, StudyPlan)
    who = assign(STUDY)["alice"]
    assert plan.condition == who.condition and plan.devices == list(who.devices)
    assert (
        plan.consent == "You agree."
        and len(plan.tlx_pairs) == 15
        and plan.likert_items == {"easy": "It was easy."}
    )
    phases = [s.phase for s in plan.steps if s.block == "b1"]
    assert phases[0] == "pre" and phases[-2:] == ["survey", "survey"]
    assert effects[1].vital  # never dropped from a slow client's outbox


def test_someone_not_enrolled_or_a_gateway_without_study_gets_no_plan() -> None:
    for user, study in (("carol", True), ("alice", False)):
        _, effects = session(user, study)
        assert [type(e.msg).__name__ for e in effects if isinstance(e, Send)] == ["Welcome"]


def test_valid_answers_are_stored_then_confirmed() -> None:
    s, _ = session()
    effects = s.receive(tlx_msg(device=DEV1), 2_000_000.0)
    assert len(effects) == 1 and isinstance(effects[0], StoreSurvey)
    rec = effects[0].record
    assert (rec.user, rec.study, rec.block, rec.device, rec.kind) == (
        "alice",
        "pilot",
        "b1",
        DEV1,
        "nasa_tlx",
    )
    assert rec.score == 40.0 and rec.t == 2000.0
    done = s.survey_stored(rec)
    assert isinstance(done[0].msg, SurveySaved) and done[0].msg.score == 40.0
    lk = s.receive(json.dumps({"type": "survey", "kind": "likert", "study": "pilot", "block": "b2",
                               "device": DEV2, "answers": {"easy": 5}}), 2_000_001.0)  # fmt: skip
    assert isinstance(lk[0], StoreSurvey) and lk[0].record.score == 5.0


def test_bad_answers_are_typed_errors_and_the_session_goes_on() -> None:
    s, _ = session()
    cases = [
        (tlx_msg(ratings={"mental": 40}), ErrorCode.INVALID_SURVEY, "missing physical"),
        (tlx_msg(study="other"), ErrorCode.INVALID_SURVEY, "runs study 'pilot'"),
        (tlx_msg(pairs=["mental"] * 15), ErrorCode.INVALID_SURVEY, "pairs[5]"),
        (tlx_msg(device="joystick"), ErrorCode.INVALID, "device"),
        (tlx_msg(block="b3"), ErrorCode.INVALID_SURVEY, "your plan has no nasa_tlx after b3"),
        (tlx_msg(device=DEV2), ErrorCode.INVALID_SURVEY, f"b1 with {DEV1}, b2 with {DEV2}"),
        (
            json.dumps(
                {
                    "type": "survey",
                    "kind": "likert",
                    "study": "pilot",
                    "block": "b1",
                    "device": DEV1,
                    "answers": {"easy": 9},
                }
            ),
            ErrorCode.INVALID_SURVEY,
            "1..5",
        ),
    ]
    for raw, code, words in cases:
        effects = s.receive(raw, 2_000_000.0)
        assert not [e for e in effects if isinstance(e, StoreSurvey)]
        [(got, reason)] = errors(effects)
        assert got == code and words in reason, reason
    assert s.phase is Phase.READY
    assert isinstance(s.receive(tlx_msg(), 2_000_000.0)[0], StoreSurvey)


def test_someone_not_in_the_study_cannot_answer_for_it() -> None:
    s, _ = session("carol")
    [(code, reason)] = errors(s.receive(tlx_msg(), 2_000_000.0))
    assert code == ErrorCode.INVALID_SURVEY and "not a participant of study 'pilot'" in reason


def test_a_survey_before_hello_is_refused() -> None:
    s = Session("sid", TokenVerifier("s" * 32, False).verify, lambda: {}, study=STUDY, assignments={})
    assert errors(s.receive(tlx_msg(), 1.0))[0][0] == ErrorCode.NOT_AUTHENTICATED


def join(s: Session, task: str = "eval_pose") -> list:
    msg = {"type": "join", "task": task, "region": "local", "device": DEV1}
    return s.receive(json.dumps(msg), 2_000_000.0)


def test_a_participant_joins_nothing_before_agreeing_then_everything_after() -> None:
    s, effects = session("alice")
    assert effects[-1].msg.consented is False  # the client shows the consent gate
    [(code, reason)] = errors(join(s))
    assert code == ErrorCode.CONSENT_REQUIRED and "I agree" in reason and s.phase is Phase.READY
    store = s.receive(json.dumps({"type": "consent", "study": "pilot"}), 2_000_000.0)
    assert store == [StoreConsent("alice", "pilot", "You agree.", 2000.0)]
    assert errors(join(s))[0][0] == ErrorCode.CONSENT_REQUIRED  # not stored yet: still refused
    saved = s.consent_stored("pilot")
    assert isinstance(saved[0].msg, ConsentSaved) and saved[0].vital
    assert join(s) == [ClaimSlot("eval_pose", "local", DEV1)]


def test_consent_given_before_is_remembered_at_hello() -> None:
    s, effects = session("alice", consented=True)
    assert effects[-1].msg.consented is True
    assert join(s) == [ClaimSlot("eval_pose", "local", DEV1)]


def test_without_study_or_enrolment_nobody_needs_consent_and_none_is_accepted() -> None:
    for user, study in (("carol", True), ("alice", False)):
        s, _ = session(user, study)
        assert join(s) == [ClaimSlot("eval_pose", "local", DEV1)]
        s2, _ = session(user, study)
        [(code, _reason)] = errors(s2.receive(json.dumps({"type": "consent", "study": "pilot"}), 2e6))
        assert code == ErrorCode.INVALID
    s3, _ = session("alice")
    [(code, reason)] = errors(s3.receive(json.dumps({"type": "consent", "study": "other"}), 2e6))
    assert code == ErrorCode.INVALID and "'pilot'" in reason

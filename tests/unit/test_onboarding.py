"""The onboarding progress (gateway/onboarding.py) and the session core's `progress` request."""

from __future__ import annotations

import json

from gateway.auth import TokenVerifier, create_token
from gateway.effects import LoadProgress, Send
from gateway.gating import Policy, Requirement
from gateway.onboarding import progress
from gateway.session import Session
from protocol.messages import Progress
from protocol.profile import Entry


def cur(stage: str, kind: str, limit: float | None = None) -> dict:
    return {"curriculum": {"stage": stage, "kind": kind, "time_limit_s": limit}}


CATALOG = {
    "lift": {"curriculum": None},
    "stack": {},
    "eval_pose": cur("evaluation", "pose", 40.0),
    "calib_pose": cur("calibration", "pose"),
    "eval_position": cur("evaluation", "position", 30.0),
    "calib_position": cur("calibration", "position"),
}
POLICY = Policy({"lift": (Requirement("eval_pose", 60.0),)})


def e(best: float, attempts: int = 1) -> Entry:
    return Entry(best=best, last=best, attempts=attempts)


def test_the_curriculum_is_ordered_calibration_first_then_by_kind_and_tasks_say_what_unlocks_them() -> None:
    p = progress(CATALOG, POLICY, "keyboard", {})
    assert [(s.task, s.stage) for s in p.curriculum] == [
        ("calib_position", "calibration"),
        ("calib_pose", "calibration"),
        ("eval_position", "evaluation"),
        ("eval_pose", "evaluation"),
    ]
    assert all(s.best is None and s.attempts == 0 for s in p.curriculum)
    assert p.curriculum[3].time_limit_s == 40.0
    tasks = {t.task: t for t in p.tasks}
    assert set(tasks) == {"lift", "stack"}
    assert not tasks["lift"].unlocked and tasks["lift"].needs[0].task == "eval_pose"
    assert tasks["lift"].needs[0].best is None and not tasks["lift"].needs[0].met
    assert tasks["stack"].unlocked and tasks["stack"].needs == []


def test_next_walks_calibration_then_evaluation_then_says_everything_is_unlocked() -> None:
    p = progress(CATALOG, POLICY, "keyboard", {})
    assert p.next == "calib_pose" and "before eval_pose" in p.next_reason and "lift" in p.next_reason
    prof = {("calib_pose", "keyboard"): e(80)}
    p = progress(CATALOG, POLICY, "keyboard", prof)
    assert p.next == "eval_pose" and "no score yet" in p.next_reason
    prof[("eval_pose", "keyboard")] = e(42, 2)
    p = progress(CATALOG, POLICY, "keyboard", prof)
    assert p.next == "eval_pose" and "best 42" in p.next_reason and ">= 60" in p.next_reason
    prof[("eval_pose", "keyboard")] = e(75, 3)
    p = progress(CATALOG, POLICY, "keyboard", prof)
    assert next(t for t in p.tasks if t.task == "lift").unlocked
    assert p.next == "calib_position"  # nothing locked: the curriculum's first untried step
    step = next(s for s in p.curriculum if s.task == "eval_pose")
    assert (step.best, step.attempts) == (75, 3)
    for t in ("calib_position", "eval_position"):
        prof[(t, "keyboard")] = e(10)
    p = progress(CATALOG, POLICY, "keyboard", prof)
    assert p.next == "" and p.next_reason == "every task is unlocked with keyboard"


def test_scores_are_per_device_unless_the_requirement_takes_any() -> None:
    prof = {("eval_pose", "keyboard"): e(90), ("calib_pose", "gamepad"): e(50)}
    p = progress(CATALOG, POLICY, "gamepad", prof)
    assert not next(t for t in p.tasks if t.task == "lift").unlocked and p.next == "eval_pose"
    anyp = Policy({"lift": (Requirement("eval_pose", 60.0, any_device=True),)})
    p = progress(CATALOG, anyp, "gamepad", prof)
    lift = next(t for t in p.tasks if t.task == "lift")
    assert lift.unlocked and lift.needs[0].best == 90 and lift.needs[0].any_device


def test_the_session_reads_the_profile_and_shows_only_tasks_the_token_allows() -> None:
    s = Session("sid", TokenVerifier("s" * 32, False).verify, lambda: CATALOG, gating=POLICY)
    token = create_token("s" * 32, "ada", ["lift", "eval_pose", "calib_pose"], 3600, 1000.0)
    s.receive(json.dumps({"type": "hello", "token": token}), 1_000_000.0)
    (load,) = s.receive(json.dumps({"type": "progress", "device": "gamepad"}), 1_000_001.0)
    assert load == LoadProgress("ada", "gamepad")
    (sent,) = s.progress_loaded("gamepad", {("calib_pose", "gamepad"): e(70)})
    assert isinstance(sent, Send) and isinstance(sent.msg, Progress)
    assert [c.task for c in sent.msg.curriculum] == ["calib_pose", "eval_pose"]
    assert [t.task for t in sent.msg.tasks] == ["lift"] and sent.msg.next == "eval_pose"
    assert sent.message["type"] == "progress" and sent.message["curriculum"][0]["best"] == 70


def test_progress_requests_are_rate_limited_and_the_session_goes_on() -> None:
    s = Session("sid", TokenVerifier("s" * 32, False).verify, lambda: CATALOG, gating=POLICY)
    s.receive(json.dumps({"type": "hello", "token": create_token("s" * 32, "ada", ["*"], 3600, 1000.0)}), 1e6)
    raw = json.dumps({"type": "progress"})
    burst = [s.receive(raw, 1e6 + i) for i in range(12)]  # 12 within 12 ms
    assert all(isinstance(b[0], LoadProgress) for b in burst[:10])
    assert [e.msg.code for e in burst[10] if isinstance(e, Send)] == ["rate_limited"]
    assert isinstance(s.receive(raw, 1e6 + 1000.0)[0], LoadProgress)  # a second later: answered again

"""Task gating on curriculum scores: the policy, the profile merge, and the session core enforcing it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gateway.auth import TokenVerifier
from gateway.effects import ClaimSlot, LoadProfile, Send
from gateway.gating import Policy, PolicyError, Requirement, load_policy, parse_policy
from gateway.session import Phase, Session
from protocol import profile
from protocol.messages import ErrorCode
from protocol.profile import Entry, record_attempt

T0 = 1_800_000_000_000.0
CATALOG = {"lift": {"name": "lift"}, "eval_pose": {"name": "eval_pose"}}
POLICY = Policy({"lift": (Requirement("eval_pose", 60.0),)})


def session(policy: Policy = POLICY) -> Session:
    s = Session("sid", TokenVerifier("s" * 32, True).verify, lambda: CATALOG, gating=policy)
    s.receive(json.dumps({"type": "hello"}), T0)
    return s


def join(s: Session, task: str = "lift", device: str = "spacemouse") -> list:
    return s.receive(json.dumps({"type": "join", "task": task, "device": device}), T0)


def errors(effects: list) -> list[dict]:
    return [e.message for e in effects if isinstance(e, Send) and e.message["type"] == "error"]


def entry(best: float, attempts: int = 1) -> Entry:
    return Entry(best=best, last=best, attempts=attempts)


# ---------------------------------------------------------------- the policy
def test_an_ungated_task_is_admitted_with_no_profile() -> None:
    assert POLICY.check("eval_pose", "spacemouse", {}) is None
    assert Policy().check("lift", "spacemouse", {}) is None


def test_a_gated_task_needs_the_score_on_the_device_in_use() -> None:
    assert POLICY.check("lift", "spacemouse", {("eval_pose", "spacemouse"): entry(75)}) is None
    why = POLICY.check("lift", "spacemouse", {("eval_pose", "keyboard"): entry(95)})
    assert why is not None and "eval_pose score >= 60 with device 'spacemouse'" in why
    assert "no attempt yet" in why and "join eval_pose first" in why
    why = POLICY.check("lift", "spacemouse", {("eval_pose", "spacemouse"): entry(42)})
    assert why is not None and "your best is 42" in why


def test_any_device_requirement_takes_the_best_over_devices() -> None:
    pol = Policy({"lift": (Requirement("eval_pose", 60.0, any_device=True),)})
    assert pol.check("lift", "phone", {("eval_pose", "keyboard"): entry(61)}) is None
    assert pol.check("lift", "phone", {("eval_pose", "keyboard"): entry(59)}) is not None


def test_every_requirement_must_hold_and_the_reason_lists_what_is_missing() -> None:
    pol = Policy({"lift": (Requirement("eval_position", 50.0), Requirement("eval_pose", 60.0))})
    prof = {("eval_position", "vr"): entry(80)}
    why = pol.check("lift", "vr", prof)
    assert why is not None and "eval_pose" in why and "eval_position" not in why
    assert pol.check("lift", "vr", {**prof, ("eval_pose", "vr"): entry(60)}) is None


def test_policy_file_is_parsed_and_bad_files_are_typed_errors(tmp_path: Path) -> None:
    good = tmp_path / "gating.toml"
    good.write_text('[tasks.lift]\nrequires = [{ task = "eval_pose", min_score = 60, any_device = true }]\n')
    assert load_policy(good).requirements("lift") == (Requirement("eval_pose", 60.0, True),)
    assert load_policy("").rules == {}
    for bad in (
        '[tasks.lift]\nrequires = [{ task = "eval_pose" }]\n',
        '[tasks.lift]\nrequires = [{ task = "eval_pose", min_score = 160 }]\n',
        '[tasks.lift]\nrequires = "eval_pose"\n',
        "not toml [",
    ):
        good.write_text(bad)
        with pytest.raises(PolicyError):
            load_policy(good)
    with pytest.raises(PolicyError):
        load_policy(tmp_path / "missing.toml")
    with pytest.raises(PolicyError):
        parse_policy({"tasks": ["lift"]})


# ---------------------------------------------------------------- the profile merge
def test_record_attempt_keeps_the_best_and_counts_attempts_and_resets() -> None:
    e = record_attempt(None, {"score": 40.0, "accuracy_mm": 9.0, "x": float("nan")}, "end", 1.0)
    assert (e.best, e.last, e.attempts, e.resets) == (40.0, 40.0, 1, 0) and e.metrics == {
        "accuracy_mm": 9.0,
        "score": 40.0,
    }
    e = record_attempt(e, {"score": 70.0}, "end", 2.0)
    e = record_attempt(e, {"score": 90.0}, "reset", 3.0)  # a restarted attempt is no result
    e = record_attempt(e, {"score": 55.0}, "leave", 4.0)
    assert (e.best, e.last, e.attempts, e.resets, e.updated) == (70.0, 55.0, 4, 1, 4.0)
    assert profile.decode(profile.encode(e)) == e


def test_an_episode_left_before_any_target_is_no_attempt() -> None:
    assert not profile.counts_as_attempt({"score": 0.0, "targets_reached": 0.0}, "leave")
    assert not profile.counts_as_attempt({"score": 0.0, "targets_reached": 0.0}, "worker_reaped")
    assert profile.counts_as_attempt({"score": 12.0, "targets_reached": 1.0}, "leave")
    assert profile.counts_as_attempt({"score": 0.0, "targets_reached": 0.0}, "end")
    assert profile.counts_as_attempt({"score": 0.0, "targets_reached": 0.0}, "reset")
    assert not profile.counts_as_attempt({}, "discard", kept=False)  # no demo, no attempt


def test_profile_hash_decodes_and_skips_garbage() -> None:
    raw = {b"eval_pose|vr": profile.encode(entry(70)), b"eval_pose|kb": b"{not json"}
    assert profile.decode_profile(raw) == {("eval_pose", "vr"): entry(70)}
    with pytest.raises(ValueError):
        profile.field("eval|pose", "vr")


# ---------------------------------------------------------------- the session core
def test_gated_join_waits_for_the_profile_then_refuses_with_not_qualified() -> None:
    s = session()
    assert s.identity is not None
    assert join(s) == [LoadProfile(s.identity.user)]  # this user's profile, nothing claimed yet
    out = s.profile_loaded({("eval_pose", "spacemouse"): entry(30)})
    (err,) = errors(out)
    assert err["code"] == ErrorCode.NOT_QUALIFIED and "eval_pose" in err["reason"]
    assert s.phase is Phase.READY and s.task == ""  # the session stays up; the user can do the evaluation
    assert join(s, "eval_pose") == [ClaimSlot("eval_pose", "local", "spacemouse")]


def test_gated_join_is_admitted_once_the_score_is_there() -> None:
    s = session()
    (load,) = join(s)
    assert isinstance(load, LoadProfile)
    assert s.phase is Phase.READY  # nothing claimed before the decision
    assert s.profile_loaded({("eval_pose", "spacemouse"): entry(60)}) == [
        ClaimSlot("lift", "local", "spacemouse")
    ]
    assert s.phase is Phase.QUEUED and s.task == "lift"


def test_a_profile_arriving_after_leave_or_twice_does_nothing() -> None:
    s = session()
    join(s)
    s.receive(json.dumps({"type": "leave"}), T0)
    assert s.profile_loaded({("eval_pose", "spacemouse"): entry(99)}) == []
    assert s.phase is Phase.READY
    join(s)
    assert s.profile_loaded({("eval_pose", "spacemouse"): entry(99)})
    assert s.profile_loaded({("eval_pose", "spacemouse"): entry(99)}) == []


def test_without_a_policy_joins_go_straight_to_the_claim() -> None:
    s = session(Policy())
    assert join(s) == [ClaimSlot("lift", "local", "spacemouse")]

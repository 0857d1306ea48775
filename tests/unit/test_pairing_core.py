"""Pairing and per-arm routing in the session core (gateway/session.py, gateway/arms.py), without
sockets or Redis: the Redis side's answers are fed in as values, as the shell does."""

from __future__ import annotations

import json

import pytest

from gateway.arms import ArmRouter, arms_of, paired_arms
from gateway.auth import TokenVerifier, create_token
from gateway.session import (
    MAX_PAIR_FAILURES,
    SEQ_GAP,
    ClaimSlot,
    ClearCommands,
    ConsumePairCode,
    Control,
    FollowState,
    IssuePairCode,
    JoinArm,
    LeaveMember,
    MembersChanged,
    Phase,
    Release,
    Send,
    Session,
    StartVideo,
    StopVideo,
    StoreCommand,
)

SECRET = "unit-test-secret-0123456789abcdef"
T0 = 1_800_000_000_000.0
CATALOG = {
    "lift": {"name": "lift", "arms": ["main"]},
    "two_arm_lift": {"name": "two_arm_lift", "arms": ["right", "left"]},
}


def msg(**fields: object) -> str:
    return json.dumps(fields)


def sent(effects: list) -> list[dict]:
    return [e.message for e in effects if isinstance(e, Send)]


def errors(effects: list) -> list[str]:
    return [m["code"] for m in sent(effects) if m["type"] == "error"]


def cmd(seq: int, arm: str | None = None) -> str:
    body: dict = {
        "type": "cmd",
        "seq": seq,
        "t": T0,
        "mode": "twist",
        "twist": {"v": [0, 0, 0.1], "w": [0, 0, 0]},
    }
    if arm is not None:
        body["arm"] = arm
    return json.dumps(body)


def hello(sid: str, user: str = "ada") -> Session:
    s = Session(sid, TokenVerifier(SECRET).verify, lambda: CATALOG, pair_ttl_s=60.0)
    s.receive(msg(type="hello", token=create_token(SECRET, user, ["*"], 3600, T0 / 1000)), T0)
    return s


def first(task: str = "two_arm_lift") -> Session:
    s = hello("sid1")
    assert s.receive(msg(type="join", task=task, device="phone"), T0) == [ClaimSlot(task, "local", "phone")]
    s.claimed("assigned", worker="w1", slot=2)
    return s


def record(arm: str = "left", user: str = "ada", task: str = "two_arm_lift") -> dict:
    return {"user": user, "session": "sid1", "task": task, "region": "local", "arm": arm, "expires": T0 + 1}


def paired(arm: str = "left", last_seq: int = -1) -> Session:
    """A second connection of the same user, joined as `arm` of sid1."""
    s = hello("conn2")
    assert s.receive(msg(type="pair_join", code="abcd2345"), T0) == [ConsumePairCode("ABCD2345", None)]
    key = "" if arm == "right" else arm  # the first arm's command key is today's
    assert s.pair_code_consumed("ok", record(arm)) == [JoinArm("two_arm_lift", "local", "sid1", arm, key)]
    out = s.arm_joined("ok", "w1:2", last_seq)
    assert sent(out)[0] == {
        "type": "paired",
        "session": "sid1",
        "task": "two_arm_lift",
        "region": "local",
        "worker": "w1",
        "slot": 2,
        "arm": arm,
        "task_info": CATALOG["two_arm_lift"],
    }
    assert FollowState() in out
    # The first device stops driving the arm, its last command goes, then the worker is told.
    pair_op = Control("pair", (("arm", arm), ("user", "ada"), ("device", "phone")))
    order = [out.index(e) for e in (MembersChanged("sid1"), ClearCommands("sid1", (key,)), pair_op)]
    assert order == sorted(order)
    assert s.phase is Phase.ASSIGNED and s.id == "sid1" and s.conn_id == "conn2"
    return s


def test_arms_of_task_info_and_members() -> None:
    assert arms_of({}) == ("main",) and arms_of({"arms": ["right", "left"]}) == ("right", "left")
    assert arms_of({"arms": []}) == ("main",) and arms_of({"arms": "right"}) == ("main",)
    assert paired_arms({"primary": "1", "arm:left": "c2", "arm:": "x"}) == {"left"}


def test_single_arm_commands_keep_todays_key_and_bytes() -> None:
    s = first("lift")
    (store,) = s.receive(cmd(1), T0)
    assert store == StoreCommand(store.command) and store.arm == ""  # PoolKeys.cmd(session): today's key
    assert s.receive(cmd(2, "main"), T0)[0].arm == ""
    assert errors(s.receive(cmd(3, "left"), T0)) == ["unknown_arm"]
    assert s.receive(msg(type="leave"), T0)[0] == Release()  # never paired: released as before


def test_first_device_drives_every_arm_until_one_is_paired() -> None:
    s = first()
    assert s.receive(cmd(1), T0)[0].arm == ""  # no arm: the task's first arm, "right", today's key
    assert s.receive(cmd(2, "left"), T0)[0].arm == "left"
    (grip,) = s.receive(msg(type="gripper", closed=True, arm="left"), T0)
    assert grip.arm == "left" and grip.command.gripper_closed and grip.command.seq == 2
    (right,) = s.receive(cmd(3, "right"), T0)
    assert not right.command.gripper_closed  # one arm's gripper never closes another's
    assert errors(s.receive(cmd(4, "middle"), T0)) == ["unknown_arm"]
    assert s.receive(cmd(4, "left"), T0)[0].command.gripper_closed


def test_pair_request_issues_a_code_for_an_arm_it_drives() -> None:
    s = first()
    assert s.receive(msg(type="pair_request", arm="left"), T0) == [IssuePairCode("left", 60.0)]
    (code,) = sent(s.pair_code_issued("K7Q2M9XZ", "left", 60.0))
    assert code == {
        "type": "pair_code",
        "code": "K7Q2M9XZ",
        "session": "sid1",
        "arm": "left",
        "expires_s": 60.0,
        "url": "/?pair=K7Q2M9XZ&session=sid1",
    }
    assert errors(s.receive(msg(type="pair_request", arm="middle"), T0)) == ["unknown_arm"]
    s.members_changed({"primary": "1", "arm:left": "conn2"})
    assert errors(s.receive(msg(type="pair_request", arm="left"), T0)) == ["not_your_arm"]


def test_pair_request_needs_an_assigned_session() -> None:
    s = hello("sid1")
    assert errors(s.receive(msg(type="pair_request", arm="left"), T0)) == ["not_joined"]
    s.receive(msg(type="join", task="two_arm_lift"), T0)
    assert errors(s.receive(msg(type="pair_request", arm="left"), T0)) == ["not_assigned"]


def test_paired_device_drives_only_its_arm_and_the_first_device_loses_it() -> None:
    a, b = first(), paired("left")
    (store,) = b.receive(cmd(1), T0)  # no arm: its bound arm
    assert store.arm == "left"
    assert errors(b.receive(cmd(2, "right"), T0)) == ["not_your_arm"]
    assert errors(b.receive(msg(type="gripper", closed=True, arm="right"), T0)) == ["not_your_arm"]
    assert errors(b.receive(cmd(3, "up"), T0)) == ["unknown_arm"]
    assert b.receive(cmd(3, "left"), T0)[0].command.seq == 3  # a refused message did not eat the seq
    (arms,) = sent(a.members_changed({"primary": "1", "arm:left": "conn2"}))
    assert arms == {"type": "arms", "session": "sid1", "mine": ["right"], "paired": ["left"]}
    assert a.members_changed({"primary": "1", "arm:left": "conn2"}) == []  # no change, no message
    assert errors(a.receive(cmd(1, "left"), T0)) == ["not_your_arm"]
    assert a.receive(cmd(2), T0)[0].arm == ""
    assert errors(b.receive(msg(type="pair_request", arm="left"), T0)) == ["invalid_message"]


def test_paired_seqs_go_above_the_arms_last_command() -> None:
    """The first device's last command on the arm had seq 5000: the new device's seq 1 must not look
    older to the worker (the first device, on another gateway, may send a few more meanwhile)."""
    b = paired("left", last_seq=5000)
    (store,) = b.receive(cmd(1), T0)
    assert store.command.seq == 5000 + SEQ_GAP + 1
    (grip,) = b.receive(msg(type="gripper", closed=True), T0)
    assert grip.command.seq == 5000 + SEQ_GAP + 1
    assert b.receive(cmd(1), T0) == []  # its own stale seqs are still dropped
    b.leave()
    assert paired("left").receive(cmd(1), T0)[0].command.seq == 1  # no command on the arm yet: as sent


def test_a_reset_from_either_device_clears_every_arm_of_the_session() -> None:
    """The whole slot starts over, so no arm's last command (the other device's included) may drive
    the new episode."""
    a, b = first(), paired("left")
    a.members_changed({"primary": "1", "arm:left": "conn2"})
    assert a.receive(msg(type="reset"), T0) == [ClearCommands("sid1", ("", "left")), Control("reset")]
    assert b.receive(msg(type="discard"), T0) == [ClearCommands("sid1", ("", "left")), Control("discard")]


def test_paired_device_leaving_releases_its_arm_not_the_slot() -> None:
    a, b = first(), paired("left")
    a.receive(msg(type="pair_request", arm="left"), T0)
    out = b.receive(msg(type="leave"), T0)
    assert Control("unpair", (("arm", "left"),), ("w1", 2, "sid1")) in out
    assert ClearCommands("sid1", ("left",)) in out and MembersChanged("sid1") in out
    assert LeaveMember("sid1", "arm:left", "conn2") in out
    assert not any(isinstance(e, Release) for e in out)
    assert sent(out)[-1]["type"] == "left" and b.phase is Phase.READY and b.id == "conn2"
    assert b.member_left(1, "sid1") == []  # the first device is still there: the slot stays
    sent(a.members_changed({"primary": "1", "arm:left": "conn2"}))
    (arms,) = sent(a.members_changed({"primary": "1"}))
    assert arms["mine"] == ["right", "left"]  # the arm is free again: the first device may drive it
    assert a.receive(cmd(9, "left"), T0)[0].arm == "left"


def test_first_device_leaving_a_shared_session_keeps_the_slot_for_the_other() -> None:
    a, b = first(), paired("left")
    a.receive(msg(type="pair_request", arm="left"), T0)
    a.members_changed({"primary": "1", "arm:left": "conn2"})
    a.receive(offer(), T0)
    out = a.receive(msg(type="leave"), T0)
    assert Control("unpair", (("arm", "right"),), ("w1", 2, "sid1")) in out
    assert LeaveMember("sid1", "primary", "1") in out and StopVideo("sid1") in out
    assert not any(isinstance(e, Release) for e in out)
    assert a.member_left(1, "sid1") == []
    assert b.receive(cmd(5), T0)[0].arm == "left"  # the other device keeps driving
    # The first device's next join is a new session: the shared one lives on with the other device.
    assert a.id == "sid1.1" and a.receive(msg(type="join", task="lift"), T0) == [
        ClaimSlot("lift", "local", "keyboard")
    ]
    out = b.receive(msg(type="leave"), T0)
    assert LeaveMember("sid1", "arm:left", "conn2") in out
    assert b.member_left(0, "sid1") == [Release("sid1")]  # the last one out gives the slot back


def test_a_dropped_paired_device_is_unpaired_by_the_shell_leave() -> None:
    b = paired("right")
    out = b.leave()  # what the shell calls after the disconnect grace
    assert Control("unpair", (("arm", "right"),), ("w1", 2, "sid1")) in out
    assert ClearCommands("sid1", ("",)) in out  # the first arm's key is today's key


@pytest.mark.parametrize(
    ("status", "code"),
    [
        ("invalid", "pair_invalid"),
        ("expired", "pair_invalid"),
        ("forbidden_user", "pair_forbidden"),
        ("wrong_session", "pair_forbidden"),
    ],
)
def test_refused_codes_are_typed_and_not_fatal(status: str, code: str) -> None:
    s = hello("conn2")
    s.receive(msg(type="pair_join", code="ABCD2345", session="sid9"), T0)
    out = s.pair_code_consumed(status)
    assert errors(out) == [code] and sent(out)[0]["fatal"] is False and s.phase is Phase.READY
    assert s.receive(msg(type="ping", t=1), T0)  # still connected and answering


def test_arm_taken_or_session_ended_is_refused() -> None:
    for status in ("taken", "ended"):
        s = hello("conn2")
        s.receive(msg(type="pair_join", code="ABCD2345"), T0)
        s.pair_code_consumed("ok", record())
        assert errors(s.arm_joined(status)) == ["pair_invalid"] and s.phase is Phase.READY


def test_a_code_for_a_task_the_token_does_not_allow_is_refused() -> None:
    s = Session("conn2", TokenVerifier(SECRET).verify, lambda: CATALOG)
    s.receive(msg(type="hello", token=create_token(SECRET, "ada", ["lift"], 3600, T0 / 1000)), T0)
    s.receive(msg(type="pair_join", code="ABCD2345"), T0)
    assert errors(s.pair_code_consumed("ok", record())) == ["forbidden_task"]


def test_code_guessing_is_bounded_per_connection() -> None:
    s = hello("conn2")
    for _ in range(MAX_PAIR_FAILURES):
        assert isinstance(s.receive(msg(type="pair_join", code="ZZZZ2345"), T0)[0], ConsumePairCode)
        s.pair_code_consumed("invalid")
    assert errors(s.receive(msg(type="pair_join", code="ZZZZ2345"), T0)) == ["pair_invalid"]


def test_pair_join_only_from_a_ready_connection() -> None:
    s = Session("conn2", TokenVerifier(SECRET).verify, lambda: CATALOG)
    assert errors(s.receive(msg(type="pair_join", code="ABCD2345"), T0)) == ["not_authenticated"]
    a = first()
    assert errors(a.receive(msg(type="pair_join", code="ABCD2345"), T0)) == ["already_joined"]
    b = hello("conn3")
    b.receive(msg(type="pair_join", code="ABCD2345"), T0)
    assert errors(b.receive(msg(type="join", task="lift"), T0)) == ["already_joined"]  # one at a time
    assert errors(b.receive(msg(type="pair_join", code="ABCD2345"), T0)) == ["already_joined"]
    assert errors(hello("c4").receive(msg(type="pair_join", code="no!"), T0)) == ["invalid_message"]


def test_leaving_while_the_arm_is_being_joined_gives_it_back() -> None:
    s = hello("conn2")
    s.receive(msg(type="pair_join", code="ABCD2345"), T0)
    s.pair_code_consumed("ok", record())
    s.phase = Phase.CLOSED  # the connection closed between the two Redis steps
    assert s.arm_joined("ok", "w1:2") == [LeaveMember("sid1", "arm:left", "conn2"), MembersChanged("sid1")]


def test_paired_video_is_its_own_viewer_of_the_session() -> None:
    b = paired("left")
    (start,) = b.receive(offer(), T0)
    assert start == StartVideo("v=0\r\n", "sid1", "two_arm_lift", "local", "w1", 2, "conn2")
    assert StopVideo("conn2") in b.leave()


def test_paired_device_is_unpaired_when_the_worker_is_lost() -> None:
    b = paired("left")
    out = b.lost("worker_lost")
    assert LeaveMember("sid1", "arm:left", "conn2") in out
    assert sent(out)[-1] == {
        "type": "released",
        "session": "conn2",
        "reason": "worker_lost",
        "rehoming": False,
    }
    assert not any(isinstance(e, ClaimSlot) for e in out) and b.phase is Phase.READY


def test_router_views() -> None:
    r = ArmRouter(("right", "left"))
    assert r.mine == ["right", "left"] and r.default == "right" and r.key_of("right") == ""
    assert r.set_paired(frozenset({"left", "ghost"})) and r.paired == {"left"}
    assert not r.set_paired(frozenset({"left"}))
    assert ArmRouter(("right", "left"), bound="left").mine == ["left"]


def offer() -> str:
    return json.dumps({"type": "rtc_offer", "sdp": "v=0\r\n"})

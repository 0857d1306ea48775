"""The gateway's session state machine, without sockets or Redis."""

from __future__ import annotations

import json

from gateway.auth import TokenVerifier, create_token
from gateway.session import (
    ClaimSlot,
    ClearCommands,
    Close,
    Control,
    Phase,
    RefreshCatalog,
    Release,
    Send,
    Session,
    StoreCommand,
    TokenBucket,
    served_regions,
)

SECRET = "unit-test-secret-0123456789abcdef"
T0 = 1_800_000_000_000.0  # ms
CATALOG = {"lift": {"name": "lift", "rate_hz": 20}}


def make(open_mode: bool = True) -> Session:
    return Session("sid", TokenVerifier(SECRET, open_mode).verify, lambda: CATALOG)


def sent(effects: list) -> list[dict]:
    return [e.message for e in effects if isinstance(e, Send)]


def errors(effects: list) -> list[str]:
    return [m["code"] for m in sent(effects) if m["type"] == "error"]


def msg(**fields: object) -> str:
    return json.dumps(fields)


def cmd(seq: int, t: float = T0) -> str:
    return msg(type="cmd", seq=seq, t=t, mode="pose", pose={"p": [0, 0, 0], "q": [1, 0, 0, 0]}, engaged=True)


def assigned(s: Session) -> Session:
    s.receive(msg(type="hello"), T0)
    assert s.receive(msg(type="join", task="lift"), T0) == [ClaimSlot("lift", "local", "keyboard")]
    out = s.claimed("assigned", worker="w1", slot=3)
    assert sent(out)[0]["type"] == "assigned" and sent(out)[0]["task_info"]["rate_hz"] == 20
    return s


def test_happy_path_hello_join_assigned_cmd_leave() -> None:
    s = make()
    welcome = sent(s.receive(msg(type="hello"), T0))[0]
    assert welcome["type"] == "welcome" and welcome["tasks"] == ["lift"]
    assigned(s)
    assert s.phase is Phase.ASSIGNED
    (store,) = s.receive(cmd(1), T0 + 50)
    assert isinstance(store, StoreCommand) and store.command.t_recv == T0 + 50 and store.command.seq == 1
    clear = ClearCommands("sid", ("",))  # the last command never drives the next episode
    assert s.receive(msg(type="reset"), T0) == [clear, Control("reset")]
    assert s.receive(msg(type="discard"), T0) == [clear, Control("discard")]
    ended = Control("end", (("operator_success", "1"),))
    assert s.receive(msg(type="end", success=True), T0) == [clear, ended]
    out = s.receive(msg(type="leave"), T0)
    assert isinstance(out[0], Release) and sent(out)[0]["type"] == "left"
    assert s.phase is Phase.READY


def twist(seq: int, v: list[float]) -> str:
    return msg(type="cmd", seq=seq, t=T0, mode="twist", twist={"v": v, "w": [0, 0, 0]})


def test_a_gripper_change_after_discard_does_not_resend_the_last_episodes_motion() -> None:
    """A key held through Discard: the gripper press that follows keeps the arm still, not moving
    at the old episode's last velocity (the worker applies any seq in a fresh episode)."""
    s = assigned(make())
    (moving,) = s.receive(twist(5, [0.1, 0.0, 0.0]), T0)
    assert isinstance(moving, StoreCommand) and moving.command.twist is not None
    clear, _ = s.receive(msg(type="discard"), T0 + 10)
    assert clear == ClearCommands("sid", ("",))
    (grip,) = s.receive(msg(type="gripper", closed=True), T0 + 20)
    assert isinstance(grip, StoreCommand) and grip.command.gripper_closed
    assert grip.command.twist is None and grip.command.t_recv == T0 + 20
    assert grip.command.seq == 5  # no new seq: the worker starts the new episode from -1
    (newer,) = s.receive(twist(6, [0.0, 0.1, 0.0]), T0 + 30)
    assert isinstance(newer, StoreCommand) and newer.command.gripper_closed  # the pressed gripper stays


def test_queued_then_assigned_and_commands_refused_while_queued() -> None:
    s = make()
    s.receive(msg(type="hello"), T0)
    s.receive(msg(type="join", task="lift"), T0)
    assert sent(s.claimed("queued", position=2, length=5))[0]["position"] == 2
    assert errors(s.receive(cmd(1), T0)) == ["not_assigned"]
    assert sent(s.claimed("assigned", worker="w", slot=0))[0]["type"] == "assigned"


def test_out_of_order_and_unknown_inputs_keep_the_session() -> None:
    s = make()
    assert errors(s.receive(cmd(1), T0)) == ["not_authenticated"]  # fatal
    s = make()
    s.receive(msg(type="hello"), T0)
    assert errors(s.receive(cmd(1), T0)) == ["not_joined"]
    assert s.receive(msg(type="join", task="juggle"), T0) == [RefreshCatalog()]
    assert errors(s.catalog_refreshed()) == ["unknown_task"]
    assert s.catalog_refreshed() == []  # nothing waits any more
    assigned(s)
    assert errors(s.receive(msg(type="join", task="lift"), T0)) == ["already_joined"]
    assert errors(s.receive("{{{", T0)) == ["bad_json"]
    assert errors(s.receive(msg(type="hello"), T0)) == ["invalid_message"]
    assert s.phase is Phase.ASSIGNED
    assert isinstance(s.receive(cmd(1), T0)[0], StoreCommand)


def test_stale_commands_are_ignored() -> None:
    s = assigned(make())
    assert s.receive(cmd(5), T0)
    assert s.receive(cmd(5), T0 + 10) == []
    assert s.receive(cmd(4), T0 + 20) == []
    assert s.receive(cmd(6), T0 + 30)


def test_auth_errors_close_and_release() -> None:
    s = make(open_mode=False)
    out = s.receive(msg(type="hello", token="forged"), T0)
    assert errors(out) == ["auth_invalid"] and isinstance(out[-1], Close)
    assert s.phase is Phase.CLOSED and s.receive(msg(type="hello"), T0) == []


def test_token_expiry_during_the_session_closes_it() -> None:
    s = make(open_mode=False)
    token = create_token(SECRET, "ada", ["lift"], 10, T0 / 1000)
    s.receive(msg(type="hello", token=token), T0)
    assigned_effects = s.receive(msg(type="join", task="lift"), T0)
    assert assigned_effects
    s.claimed("assigned", worker="w", slot=0)
    out = s.receive(cmd(1), T0 + 11_000)
    assert errors(out) == ["auth_expired"]
    assert any(isinstance(e, Release) for e in out) and isinstance(out[-1], Close)


def test_forbidden_task() -> None:
    s = Session("sid", TokenVerifier(SECRET).verify, lambda: {**CATALOG, "stack": {}})
    s.receive(msg(type="hello", token=create_token(SECRET, "ada", ["stack"], 60, T0 / 1000)), T0)
    assert errors(s.receive(msg(type="join", task="lift"), T0)) == ["forbidden_task"]


def test_gripper_carries_into_commands() -> None:
    s = assigned(make())
    (store,) = s.receive(msg(type="gripper", closed=True), T0)
    assert isinstance(store, StoreCommand) and store.command.gripper_closed and store.command.twist is None
    (store,) = s.receive(cmd(1), T0)
    assert store.command.gripper_closed


def test_rate_limit_drops_beyond_twice_the_control_rate_and_warns_once() -> None:
    s = assigned(make())
    outs = [s.receive(cmd(i), T0 + i * 5) for i in range(1, 201)]  # 200 Hz for one second
    stored = sum(1 for o in outs if o and isinstance(o[0], StoreCommand))
    assert 20 + 40 * 0.9 <= stored <= 20 + 40 + 1
    assert sum(errors(o).count("rate_limited") for o in outs) == 1
    assert s.commands_dropped == 200 - stored


def test_worker_loss_rehomes_ahead_of_the_queue() -> None:
    s = assigned(make())
    out = s.lost("worker_lost")
    assert sent(out)[0] == {"type": "released", "session": "sid", "reason": "worker_lost", "rehoming": True}
    assert out[-1] == ClaimSlot("lift", "local", "keyboard", front=True)
    assert s.phase is Phase.QUEUED


def test_token_bucket() -> None:
    b = TokenBucket(rate=10, burst=2)
    assert [b.allow(0.0) for _ in range(3)] == [True, True, False]
    assert b.allow(0.1) and not b.allow(0.1)


# ---------------------------------------------------------------- video signaling and latency reports
OFFER = "v=0\r\n" + "a=x\r\n" * 1500  # ~9 KB: over the 4 KiB message limit, under the offer limit


def offer() -> str:
    return json.dumps({"type": "rtc_offer", "sdp": OFFER})


def test_rtc_offer_needs_an_assigned_session_and_names_only_its_own() -> None:
    from gateway.session import StartVideo, StopVideo

    s = make()
    s.receive(msg(type="hello"), T0)
    assert errors(s.receive(offer(), T0)) == ["not_joined"]
    s.receive(msg(type="join", task="lift"), T0)
    s.claimed("queued", position=1, length=1)
    assert errors(s.receive(offer(), T0)) == ["not_assigned"]
    s.claimed("assigned", worker="w1", slot=3)
    (start,) = s.receive(offer(), T0)
    assert start == StartVideo(OFFER, "sid", "lift", "local", "w1", 3)
    again = s.receive(offer(), T0)  # a new offer replaces the old peer connection
    assert again[0] == StopVideo("sid") and isinstance(again[1], StartVideo)
    assert s.receive(msg(type="rtc_close"), T0) == [StopVideo("sid")]
    assert s.receive(msg(type="rtc_close"), T0) == []  # nothing left to close


def test_video_stops_on_leave_and_on_worker_loss() -> None:
    from gateway.session import StopVideo

    s = assigned(make())
    s.receive(offer(), T0)
    out = s.receive(msg(type="leave"), T0)
    assert isinstance(out[0], Release) and StopVideo("sid") in out
    s = assigned(make())
    s.receive(offer(), T0)
    out = s.lost("worker_lost")
    assert out[0] == StopVideo("sid") and out[-1] == ClaimSlot("lift", "local", "keyboard", front=True)


def test_only_rtc_offer_may_exceed_the_message_limit() -> None:
    s = assigned(make())
    big = json.dumps({"type": "ping", "t": T0, "pad": "x" * 5000})
    assert errors(s.receive(big, T0)) == ["too_large"]
    assert errors(s.receive(json.dumps({"type": "rtc_offer", "sdp": "x" * 18_000}), T0)) == ["too_large"]
    over_sdp = json.dumps({"type": "rtc_offer", "sdp": "x" * 16_500})  # the sdp field's own bound
    assert errors(s.receive(over_sdp, T0)) == ["invalid_message"]
    sneaky = json.dumps({"type": "rtc_offer", "pad": "x" * 9000, "t": T0, "type2": "ping"})
    sneaky = sneaky.replace('"type2"', '"type"')  # a second "type" must not smuggle a big message in
    assert errors(s.receive(sneaky, T0)) == ["too_large"]


def test_latency_reports_become_metrics_effects_with_bounds() -> None:
    from gateway.session import ReportLatency

    s = assigned(make())
    assert s.receive(msg(type="latency", rtt_ms=31.5, frame_ms=57), T0) == [
        ReportLatency("lift", "local", 31.5, 57.0)
    ]
    assert s.receive(msg(type="latency", rtt_ms=20), T0) == [ReportLatency("lift", "local", 20.0, None)]
    assert errors(s.receive(msg(type="latency", rtt_ms=-1), T0)) == ["invalid_message"]
    assert errors(s.receive(msg(type="latency", frame_ms=1e9), T0)) == ["invalid_message"]


def test_a_join_that_misses_the_catalog_waits_for_one_refresh() -> None:
    """A worker registered after the gateway's last read: the join asks for a fresh catalog first."""
    catalog: dict[str, dict] = {}
    pools: dict[str, frozenset[str]] = {}
    s = Session("sid", TokenVerifier(SECRET, True).verify, lambda: catalog, lambda: pools)
    s.receive(msg(type="hello"), T0)
    assert s.receive(msg(type="join", task="lift", device="gamepad"), T0) == [RefreshCatalog()]
    catalog.update(CATALOG)
    pools["lift"] = frozenset({"local"})
    assert s.catalog_refreshed() == [ClaimSlot("lift", "local", "gamepad")]
    assert s.phase is Phase.QUEUED


def test_joining_a_region_no_worker_serves_is_unknown_region_naming_the_served_ones() -> None:
    pools = {"lift": frozenset({"local", "eu"})}
    s = Session("sid", TokenVerifier(SECRET, True).verify, lambda: CATALOG, lambda: pools)
    welcome = sent(s.receive(msg(type="hello"), T0))[0]
    assert welcome["regions"] == {"lift": ["eu", "local"]}
    assert s.receive(msg(type="join", task="lift", region="mars"), T0) == [RefreshCatalog()]
    (err,) = sent(s.catalog_refreshed())
    assert err["code"] == "unknown_region" and "eu, local" in err["reason"] and not err["fatal"]
    assert s.phase is Phase.READY
    assert s.receive(msg(type="join", task="lift", region="eu"), T0) == [ClaimSlot("lift", "eu", "keyboard")]


def test_served_regions_from_pool_names() -> None:
    assert served_regions(["lift:local", "lift:eu", "stack:local", "junk"]) == {
        "lift": frozenset({"local", "eu"}),
        "stack": frozenset({"local"}),
    }


def test_estop_goes_to_the_worker_at_once_even_when_rate_limited() -> None:
    s = assigned(make())
    for i in range(1, 200):  # far beyond the rate limit: commands are being dropped
        s.receive(cmd(i), T0 + 100)
    assert s.receive(msg(type="estop"), T0 + 100) == [Control("estop")]


def test_estop_needs_a_slot() -> None:
    s = make()
    assert errors(s.receive(msg(type="estop"), T0)) == ["not_authenticated"]
    s = make()
    s.receive(msg(type="hello"), T0)
    assert errors(s.receive(msg(type="estop"), T0)) == ["not_assigned"]


def test_the_operators_newest_frame_goes_to_the_worker_with_the_command() -> None:
    s = make()
    assigned(s)
    (store,) = s.receive(cmd(1), T0)
    assert store.command.frame is None  # a client that shows no video reports none
    base = json.loads(cmd(2))
    (store,) = s.receive(json.dumps({**base, "frame": 1234}), T0 + 50)
    assert store.command.frame == 1234
    (store,) = s.receive(json.dumps({**json.loads(cmd(3)), "frame": -1}), T0 + 100)
    assert store.command.frame == -1  # no picture yet
    assert errors(s.receive(json.dumps({**json.loads(cmd(4)), "frame": -2}), T0)) == ["invalid_message"]

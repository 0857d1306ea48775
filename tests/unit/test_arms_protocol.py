"""Multi-arm protocol fields (BIMANUAL.md items 1-4): arm on cmd/gripper, per-arm command keys and
per-arm state, with single-arm wire bytes unchanged."""

from __future__ import annotations

import msgspec
import pytest

from protocol.keys import PoolKeys
from protocol.messages import (
    ArmState,
    Cmd,
    EePose,
    ErrorCode,
    Gripper,
    Pose,
    ProtocolError,
    State,
    parse_client_message,
    state_encoder,
)

POSE = {"p": [0.1, 0.2, 0.3], "q": [1, 0, 0, 0]}


def test_cmd_and_gripper_carry_an_optional_arm() -> None:
    raw = msgspec.json.encode(
        {"type": "cmd", "seq": 1, "t": 5.0, "mode": "pose", "pose": POSE, "arm": "left"}
    )
    msg = parse_client_message(raw)
    assert isinstance(msg, Cmd) and msg.arm == "left"
    grip = parse_client_message(b'{"type": "gripper", "closed": true, "arm": "right"}')
    assert isinstance(grip, Gripper) and grip.arm == "right" and grip.closed
    # Missing: the connection's own arm (None here; the gateway resolves it).
    assert parse_client_message(b'{"type": "gripper", "closed": false}').arm is None  # type: ignore[union-attr]


@pytest.mark.parametrize("arm", ["Left", "", "a" * 40, "le ft", 3])
def test_a_malformed_arm_name_is_invalid(arm: object) -> None:
    with pytest.raises(ProtocolError) as err:
        parse_client_message(msgspec.json.encode({"type": "gripper", "closed": True, "arm": arm}))
    assert err.value.code == ErrorCode.INVALID and not err.value.fatal


def test_single_arm_client_bytes_are_unchanged() -> None:
    """A client that never names an arm encodes exactly what it did before the field existed."""
    cmd = Cmd(seq=3, t=1.0, mode="pose", pose=Pose(p=[0.0, 0.0, 0.0], q=[1.0, 0.0, 0.0, 0.0]), engaged=True)
    assert msgspec.json.encode(cmd) == (
        b'{"type":"cmd","seq":3,"t":1.0,"mode":"pose","pose":{"p":[0.0,0.0,0.0],"q":[1.0,0.0,0.0,0.0]},'
        b'"engaged":true}'
    )
    assert msgspec.json.encode(Gripper(closed=True)) == b'{"type":"gripper","closed":true}'
    assert b'"arm":"left"' in msgspec.json.encode(Gripper(closed=True, arm="left"))


def test_arm_error_codes_are_typed_and_not_fatal() -> None:
    assert ErrorCode.UNKNOWN_ARM == "unknown_arm" and ErrorCode.NOT_YOUR_ARM == "not_your_arm"
    assert ErrorCode.UNKNOWN_ARM not in ErrorCode.FATAL and ErrorCode.NOT_YOUR_ARM not in ErrorCode.FATAL


def test_command_key_per_arm() -> None:
    pool = PoolKeys("two_arm_lift", "local")
    assert pool.cmd("s1") == "cobalt:{two_arm_lift:local}:cmd:s1"
    assert pool.cmd("s1", "") == pool.cmd("s1")  # the first arm keeps today's key
    assert pool.cmd("s1", "left") == "cobalt:{two_arm_lift:local}:cmd:s1:left"
    assert pool.cmd("s1", "left") != pool.cmd("s1", "right")
    with pytest.raises(ValueError):
        pool.cmd("s1", "Bad Arm")


def _state(**over: object) -> State:
    base = dict(
        session="s",
        worker="w",
        tick=1,
        seq=2,
        t_sent=1.0,
        t_recv=2.0,
        t_applied=3.0,
        ee=EePose([0.1, 0.2, 0.3], [1.0, 0.0, 0.0, 0.0]),
        gripper=1.0,
        success=False,
        cutoff=False,
        clamped=False,
        episode=0,
        step=1,
    )
    base.update(over)
    return State(**base)  # type: ignore[arg-type]


def test_single_arm_state_carries_no_arms_key() -> None:
    raw = state_encoder.encode(_state())
    assert b"arms" not in raw
    assert raw.endswith(b'"step":1,"stage":0,"obs":null}')  # the other defaults are still sent
    assert not msgspec.json.decode(raw, type=State).arms


def test_two_arm_state_round_trips_every_arm() -> None:
    right = ArmState(EePose([0.1, -0.2, 1.0], [0.0, 1.0, 0.0, 0.0]), 0.5, cutoff=False, clamped=True)
    left = ArmState(EePose([0.1, 0.2, 1.0], [0.0, 1.0, 0.0, 0.0]), 1.0, cutoff=True, clamped=False)
    raw = state_encoder.encode(_state(arms={"right": right, "left": left}))
    back = msgspec.json.decode(raw, type=State)
    assert back.arms == {"right": right, "left": left}
    assert list(msgspec.json.decode(raw)["arms"]) == ["right", "left"]  # robot order kept
    assert msgspec.json.decode(raw)["arms"]["left"]["cutoff"] is True


def test_single_arm_tasks_list_one_arm_main() -> None:
    from worker.tasks import all_tasks

    for task in all_tasks():
        if len(task.arms) == 1:
            info = task.info()
            assert info["arms"] == ["main"] and "arm_workspaces" not in info, task.name

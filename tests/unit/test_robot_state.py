"""The robot station's `state` is a typed `RobotState` that extends `State`: a simulation worker's
states keep their exact bytes, and a robot state is a simulation state plus the robot's fields."""

from __future__ import annotations

import msgspec
import numpy as np

from protocol.messages import EePose, RobotFault, RobotReport, RobotState, State, state_encoder
from worker.robot.core import Publish, RobotCore, TickInput
from worker.robot.driver import RobotReading
from worker.robot.limits import RobotLimits

COMMON = dict(
    session="s1",
    worker="w-1",
    tick=7,
    seq=3,
    t_sent=1000.5,
    t_recv=1001.25,
    t_applied=1003.0,
    ee=EePose([0.1, 0.2, 0.3], [1.0, 0.0, 0.0, 0.0]),
    gripper=0.5,
    success=False,
    cutoff=False,
    clamped=True,
    episode=2,
    step=9,
)
# A simulation worker's state as main encoded it before RobotState existed (the wire format clients
# and recorded streams rely on): any change to State's fields, order or defaults breaks this.
SIM_BYTES = (
    b'{"type":"state","session":"s1","worker":"w-1","tick":7,"seq":3,"t_sent":1000.5,"t_recv":1001.25,'
    b'"t_applied":1003.0,"ee":{"p":[0.1,0.2,0.3],"q":[1.0,0.0,0.0,0.0]},"gripper":0.5,"success":false,'
    b'"cutoff":false,"clamped":true,"episode":2,"step":9,"stage":0,"obs":null}'
)


def test_a_simulation_state_encodes_byte_identical_to_before() -> None:
    assert state_encoder.encode(State(**COMMON)) == SIM_BYTES  # type: ignore[arg-type]


def test_a_robot_state_is_the_simulation_state_then_the_robots_fields() -> None:
    fault = RobotFault("reflex", ["cartesian_reflex"], "collision", "send reset")
    report = RobotReport("reflex", 12.5, [0.0] * 7, EePose([0.5, 0.0, 0.4], [0.0, 1.0, 0.0, 0.0]))
    robot = RobotState(**COMMON, hold="fault", fault=fault, recover="send reset", robot=report)  # type: ignore[arg-type]
    raw = state_encoder.encode(robot)
    assert raw.startswith(SIM_BYTES[:-1] + b',"hold":"fault","estop":false,"fault":{')
    assert msgspec.json.decode(raw, type=State) == State(**COMMON)  # type: ignore[arg-type]
    back = msgspec.json.decode(raw, type=RobotState)
    assert back == robot and "recovery_failed" not in msgspec.json.decode(raw)["fault"]
    failed = msgspec.structs.replace(fault, recovery_failed=True)
    assert msgspec.json.decode(state_encoder.encode(failed))["recovery_failed"] is True


def test_the_core_publishes_a_typed_robot_state() -> None:
    core = RobotCore(RobotLimits(), "robot-1")
    reading = RobotReading(
        q=(0.1,) * 7,
        dq=(0.0,) * 7,
        ee_pos=np.array([0.5, 0.0, 0.4]),
        ee_quat=np.array([0.0, 1.0, 0.0, 0.0]),
        gripper_width=0.04,
        mode="move",
        robot_time_s=3.25,
    )
    attach = {"op": "attach", "slot": "0", "session": "s1", "user": "u", "device": "phone"}
    core.step(TickInput(now_ms=1e12, reading=reading, control=[attach], command=None))
    out = core.step(TickInput(now_ms=1e12 + 50, reading=reading, control=[], command=None))
    (pub,) = [e for e in out if isinstance(e, Publish)]
    msg = msgspec.json.decode(state_encoder.encode(pub.message), type=RobotState)  # what a client gets
    assert isinstance(pub.message, RobotState) and msg == pub.message
    assert (msg.hold, msg.estop, msg.fault, msg.recover) == ("no_command", False, None, None)
    assert msg.robot is not None and msg.robot.time == 3.25 and msg.robot.q == [0.1] * 7
    assert msg.gripper == 0.5 and msg.ee.p == [0.5, 0.0, 0.4] and msg.robot.target.p == [0.5, 0.0, 0.4]

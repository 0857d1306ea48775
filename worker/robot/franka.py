"""The Franka driver: franky (libfranka underneath) as a thin shell under the robot core.

Each control cycle the core hands over one absolute Cartesian target; it becomes an asynchronous
`CartesianMotion` that replaces the running one, so franky's Ruckig planner takes over from the
arm's current velocity and bounds velocity, acceleration and jerk (scaled by `dynamics`, the
relative dynamics factor) on top of the core's own limits. The robot's reflexes surface in two ways,
both reported as plain values: the state's robot mode and error flags, and the `ControlException`
that aborts a motion (caught here, kept as the reading's `message` until a recovery succeeds).

A lost connection is not resumed by libfranka: once a call timed out (`NetworkException`, e.g. "UDP
receive: Timeout" while franky-sim was frozen with SIGSTOP), every later call on that Robot or Gripper
raised again ("Net Exception"), each after a 1 s timeout. So the driver reports the connection lost
(mode `disconnected`) without calling franky again, and `recover` opens new connections to the same
host before the error recovery when it is lost or when the core asks (`reconnect`: the arm's clock
stood still, its state froze, or the connection was lost).

franky is an optional dependency (`pip install cobalt-teleop[robot]`), imported on `connect`.
"""

from __future__ import annotations

import logging
import re
import time
from typing import Any

import numpy as np

from worker.robot.driver import RobotReading

log = logging.getLogger("cobalt.robot.franka")
# Every franky call is guarded with `except Exception`: besides franky.Exception it raises plain
# RuntimeErrors (e.g. "Motion planner failed with error code -111" from Ruckig after a stop). Any of
# them is an aborted motion to report and recover, never a reason for the worker to die.
_CAMEL = re.compile(r"(?<!^)(?=[A-Z])")
RERAISE_WINDOW_S = 3.0  # after a recovery, the same exception raised again is the old one
_PLANNER_FAILED = "Motion planner failed"
PLANNER_FAULTS, PLANNER_WINDOW_S = 3, 2.0  # this many planner failures within the window: a fault
_NET_LOST = "Net Exception"  # what franky raises (a RuntimeError) on a connection that timed out before


def _mode_name(mode: Any) -> str:
    """franky.RobotMode.UserStopped -> "user_stopped"."""
    name = getattr(mode, "name", str(mode)).split(".")[-1]
    return _CAMEL.sub("_", name).lower()


class FrankaDriver:
    """One Franka arm and its hand, by FCI host name or address."""

    name = "franka"

    def __init__(
        self,
        host: str,
        dynamics: float = 0.15,
        realtime: bool = False,
        gripper: bool = True,
        grasp_force: float = 20.0,
        gripper_speed: float = 0.05,
    ) -> None:
        if not 0.0 < dynamics <= 1.0:
            raise ValueError(
                f"dynamics (franky's relative dynamics factor) must be in (0, 1], got {dynamics}"
            )
        self.host = host
        self.dynamics = dynamics
        self.realtime = realtime
        self.use_gripper = gripper
        self.grasp_force = grasp_force
        self.gripper_speed = gripper_speed
        self.max_gripper_width = 0.08
        self._franky: Any = None
        self._robot: Any = None
        self._gripper: Any = None
        self._error_names: list[str] = []
        self._message = ""
        self._recovered, self._recovered_until = "", 0.0
        self._last: RobotReading | None = None
        self._width = 0.0
        self._gripper_future: Any = None
        self._planner_failures: list[float] = []
        self._lost = False  # a franky call timed out: the connections are dead until reconnected
        self._retired: list[Any] = []  # old Grippers (and their futures) with an operation pending

    def connect(self) -> None:
        import franky  # the optional extra: only a robot worker needs it

        self._franky = franky
        self._error_names = [n for n in dir(franky.Errors) if not n.startswith("_")]
        self._open()
        log.info("connected to the Franka at %s (dynamics factor %.2f)", self.host, self.dynamics)

    def _open(self) -> None:
        """franky's connections to the arm and its hand (raises if they cannot be made)."""
        franky = self._franky
        config = franky.RealtimeConfig.Enforce if self.realtime else franky.RealtimeConfig.Ignore
        self._robot = franky.Robot(self.host, realtime_config=config)
        factor = franky.RelativeDynamicsFactor(self.dynamics, self.dynamics, self.dynamics)
        self._robot.relative_dynamics_factor = factor
        if self._robot.has_errors:
            log.warning("the arm reports errors at connect; running its automatic recovery")
            self._robot.recover_from_errors()
        if self.use_gripper:
            self._gripper = franky.Gripper(self.host)
            self.max_gripper_width = float(self._gripper.max_width) or self.max_gripper_width
            self._width = float(self._gripper.width)
        self._lost = False

    def _reconnect(self) -> bool:
        """Replace the connections with new ones to the same host: the old ones' state stopped updating
        or they were lost, and neither comes back by itself."""
        log.warning("reconnecting to the Franka at %s", self.host)
        robot, gripper, future = self._robot, self._gripper, self._gripper_future
        self._robot = self._gripper = self._gripper_future = None
        if robot is not None:
            try:  # a frozen connection may still take a stop
                robot.stop()
            except Exception as exc:
                log.debug("stop before reconnecting: %s", exc)
        if gripper is not None and future is not None:
            try:
                done = bool(future.wait(1.0))
            except Exception as exc:
                log.debug("gripper operation before reconnecting: %s", exc)
                done = True
            if not done:  # kept alive: destroying a Gripper with an operation pending crashes the process
                self._retired += [gripper, future]
        del robot, gripper, future  # franky closes the old connections as they are destroyed
        try:
            self._open()
        except Exception as exc:
            self._lost = True
            self._message = f"reconnecting failed: {type(exc).__name__}: {exc}"
            log.warning("reconnecting to the Franka at %s failed: %s", self.host, exc)
            return False
        self._planner_failures = []
        log.info("reconnected to the Franka at %s", self.host)
        return True

    # ------------------------------------------------------------ reading
    def read(self) -> RobotReading:
        if self._lost or self._robot is None:
            return self._disconnected()  # no call on a dead connection: each would block for 1 s
        try:
            self._robot.poll_motion()  # raises what aborted the last motion (e.g. a reflex)
        except Exception as exc:
            self._aborted(exc)
        if self._lost:
            return self._disconnected()
        try:
            s = self._robot.state
        except Exception as exc:  # e.g. NetworkException: the arm's network is gone
            self._aborted(exc)
            return self._disconnected()
        ee = s.O_T_EE
        x, y, z, w = np.asarray(ee.quaternion, dtype=float)
        errors = tuple(n for n in self._error_names if getattr(s.current_errors, n, False))
        if self._gripper is not None and not self._lost:
            try:
                self._width = float(self._gripper.width)
            except Exception as exc:
                self._aborted(exc)
            if self._lost:  # the hand's connection timed out (the arm's goes with it)
                return self._disconnected()
        reading = RobotReading(
            q=tuple(float(v) for v in s.q),
            dq=tuple(float(v) for v in s.dq),
            ee_pos=np.asarray(ee.translation, dtype=float).copy(),
            ee_quat=np.array([w, x, y, z]) if w >= 0 else -np.array([w, x, y, z]),
            gripper_width=self._width,
            mode=_mode_name(s.robot_mode),
            robot_time_s=float(s.time.to_sec()),
            errors=errors,
            message=self._message,
        )
        self._last = reading
        return reading

    def _disconnected(self) -> RobotReading:
        last = self._last
        if last is None:
            zeros = (0.0,) * 7
            return RobotReading(
                zeros,
                zeros,
                np.zeros(3),
                np.array([1.0, 0, 0, 0]),
                0.0,
                "disconnected",
                0.0,
                message=self._message,
            )
        return RobotReading(
            last.q,
            (0.0,) * 7,
            last.ee_pos,
            last.ee_quat,
            last.gripper_width,
            "disconnected",
            last.robot_time_s,
            last.errors,
            self._message,
        )

    def _aborted(self, exc: BaseException) -> None:
        text = f"{type(exc).__name__}: {exc}"
        if isinstance(exc, self._franky.NetworkException) or _NET_LOST in text:
            if not self._lost:
                log.warning("the connection to the arm is lost: %s", text)
            self._lost = True
        if _PLANNER_FAILED in text:
            # Ruckig (franky's trajectory generator, on this side of the network) found no trajectory
            # for one target, typically a tiny move right after a stop motion: that motion ended with
            # the arm at rest, the arm itself is fine, and the next cycle's target starts afresh. Only
            # a run of them is a fault for the operator to reset.
            now = time.monotonic()
            self._planner_failures = [t for t in self._planner_failures if now - t < PLANNER_WINDOW_S] + [now]
            if len(self._planner_failures) < PLANNER_FAULTS:
                log.info("a motion was dropped by the planner (%s); the next target starts afresh", text)
                return
        if text == self._recovered and time.monotonic() < self._recovered_until:
            # franky may hand the aborted motion's exception over once more after the recovery.
            log.debug("ignoring the recovered error raised again: %s", text)
            return
        if text != self._message:
            log.warning("the arm stopped: %s", text)
        self._message = text

    # ------------------------------------------------------------ commands
    def move_to(self, pos: np.ndarray, quat: np.ndarray) -> None:
        franky = self._franky
        if self._message or self._lost:
            return  # a faulted arm takes no motion until it is recovered
        w, x, y, z = (float(v) for v in quat)
        target = franky.Affine(np.asarray(pos, dtype=float), np.array([x, y, z, w]))
        try:
            self._robot.move(franky.CartesianMotion(target), asynchronous=True)
        except Exception as exc:
            self._aborted(exc)

    def stop(self) -> None:
        franky = self._franky
        if self._lost or self._robot is None:
            return  # nothing reaches the arm: its own watchdog stops it when the connection drops
        try:
            self._robot.move(franky.CartesianStopMotion(), asynchronous=True)
        except Exception as exc:
            log.warning("stop motion refused (%s); stopping every motion", exc)
            try:
                self._robot.stop()
            except Exception as exc2:
                self._aborted(exc2)

    def set_gripper(self, closed: bool) -> None:
        if self._gripper is None or self._lost:
            return
        try:
            if closed:  # grasp whatever is between the fingers: wide tolerances, a bounded force
                width = self.max_gripper_width
                self._gripper_future = self._gripper.grasp_async(
                    0.0, self.gripper_speed, self.grasp_force, epsilon_inner=width, epsilon_outer=width
                )
            else:
                self._gripper_future = self._gripper.move_async(self.max_gripper_width, self.gripper_speed)
        except Exception as exc:
            log.warning("gripper command failed: %s", exc)

    def recover(self, reconnect: bool = False) -> bool:
        # A lost connection is never recovered in place: reconnect whether or not the core asked.
        if (reconnect or self._lost or self._robot is None) and not self._reconnect():
            return False
        try:  # collect what the aborted motion raises, so it is not reported again after recovery
            self._robot.join_motion(0.5)
        except Exception as exc:
            log.info("the aborted motion ended with: %s", exc)
        try:
            ok = bool(self._robot.recover_from_errors())
            deadline = time.monotonic() + 1.0
            while not ok and time.monotonic() < deadline:
                # franky answers from the state it had before the arm's next one came in: look again.
                time.sleep(0.02)
                ok = not self._robot.has_errors
        except Exception as exc:
            log.warning("error recovery failed: %s", exc)
            return False
        if ok:
            self._recovered, self._recovered_until = self._message, time.monotonic() + RERAISE_WINDOW_S
            self._message = ""
            log.info("the arm recovered from its errors")
        return ok

    def close(self) -> None:
        if self._robot is None:
            return
        try:
            self._robot.stop()
        except Exception as exc:  # closing: nothing left to do about it
            log.debug("stop at close: %s", exc)
        if self._gripper_future is not None:
            # A pending gripper operation uses the Gripper: destroying it first crashes the process.
            try:
                self._gripper_future.wait(5.0)
            except Exception as exc:
                log.debug("gripper operation at close: %s", exc)
            if self._gripper is not None:
                try:
                    self._gripper.stop()
                except Exception as exc:
                    log.debug("gripper stop at close: %s", exc)
        self._gripper_future = None
        self._robot = self._gripper = None

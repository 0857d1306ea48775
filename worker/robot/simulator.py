"""A simulated Franka station: franky-sim (the libfranka network protocol over loopback, MuJoCo
inside, 1 kHz) in its own process, so the robot worker talks to it exactly as to a real arm.

    python -m worker.robot.simulator [--hostname 127.0.0.2]

prints `ready <host>` once the arm and its gripper listen (on the first free 127.x.y.z address, or
the one given), then steps the simulation in real time until SIGTERM or SIGINT.

franky-sim never raises reflexes of its own ("generally does not produce control errors", its
README says), so SIGUSR1 injects one, the way a collision would: the running motion is answered
with libfranka's `ReflexAborted` status and the streamed state carries robot mode `Reflex` with the
`cartesian_reflex` error, until the client runs the automatic error recovery. That is the one place
this module reaches into franky-sim's internals (its command table and state encoder).
"""

from __future__ import annotations

import argparse
import random
import signal
import subprocess
import sys
import threading
from typing import Any

# libfranka's franka::Errors order: index 7 is cartesian_reflex (checked against franky's names in
# tests/robot/test_franka_sim.py).
CARTESIAN_REFLEX = 7
N_ERRORS = 41


class ReflexInjector:
    """Puts one franky-sim robot server into a reflex on request; the client's recovery clears it."""

    def __init__(self, server: Any) -> None:
        from franky_sim.franka_robot_protocol import (
            AutomaticErrorRecoveryCommand,
            BaseCommand,
            MoveStatus,
            RobotCommand,
            RobotMode,
        )

        self._server = server
        self._protocol = (BaseCommand, MoveStatus, RobotCommand, RobotMode)
        self.wanted = threading.Event()  # set from a signal handler; applied between ticks
        self.active = False
        self.count = 0
        injector = self

        class Recovery(AutomaticErrorRecoveryCommand):
            def handle(self, srv: Any) -> None:
                injector.active = False
                super().handle(srv)

        server._FrankaServer__command_class_map[RobotCommand.kAutomaticErrorRecovery] = Recovery
        original = server._get_state_bytes

        def state_bytes() -> bytes:
            if not injector.active:
                return original()
            errors = tuple(i == CARTESIAN_REFLEX for i in range(N_ERRORS))
            state = server.robot_state.replace(
                robot_mode=RobotMode.kReflex, errors=errors, reflex_reason=errors
            )
            return state.pack_state()

        server._get_state_bytes = state_bytes

    def apply(self) -> None:
        """Between simulation ticks: turn a pending request into a reflex."""
        if not self.wanted.is_set():
            return
        self.wanted.clear()
        base, status, command, _mode = self._protocol
        srv = self._server
        self.active = True
        self.count += 1
        motion = srv.current_motion_id
        if motion:
            base.send_response(srv._tcp_socket, command.kMove, motion, status.kReflexAborted)
            srv.stop_motion(send_preemption_signal=False)
            srv.reset_current_motion_id()


def random_loopback() -> str:
    """A loopback address of its own (franky-sim binds the fixed ports 1337/1338 on it)."""
    return f"127.{random.randint(1, 254)}.{random.randint(1, 254)}.{random.randint(1, 254)}"


def start_simulator(
    hostname: str | None = None, timeout: float = 120.0
) -> tuple[subprocess.Popen[bytes], str]:
    """Start `python -m worker.robot.simulator` and wait for its address; the caller stops it."""
    host = hostname or random_loopback()
    proc = subprocess.Popen(
        [sys.executable, "-m", "worker.robot.simulator", "--hostname", host], stdout=subprocess.PIPE
    )
    assert proc.stdout is not None
    timer = threading.Timer(timeout, proc.kill)  # a simulator that never says ready is killed
    timer.start()
    try:
        line = proc.stdout.readline().decode()
    finally:
        timer.cancel()
    if not line.startswith("ready "):
        proc.kill()
        raise RuntimeError(f"franky-sim did not start (exit {proc.wait()}): {line!r}")
    return proc, line.split()[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m worker.robot.simulator", description=__doc__)
    parser.add_argument("--hostname", help="bind this loopback address (default: the first free one)")
    args = parser.parse_args(argv)
    try:
        from franky_sim import SimulationServer
        from franky_sim.mujoco_simulator import MujocoSimulator
    except ImportError as exc:
        print(f"franky-sim is not installed ({exc}): pip install 'cobalt-teleop[robot]'", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    kwargs = {"hostname_candidates": [args.hostname]} if args.hostname else {}
    with MujocoSimulator(enable_visualization=False) as sim:
        robot = sim.add_robot()
        with SimulationServer(sim, **kwargs) as server:
            injector = ReflexInjector(server.robot_servers[0])
            signal.signal(signal.SIGUSR1, lambda *_: injector.wanted.set())
            print(f"ready {robot.hostname}", flush=True)
            while not stop.is_set():
                injector.apply()
                server.run_once(realtime=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

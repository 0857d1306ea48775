"""`cobalt robot`: a robot station on the robot's own host — embedded Redis, the gateway and one
robot worker, so phones on the same network connect straight to it (no cluster in the loop).

    cobalt robot --driver franka --robot-host 172.16.0.2          # a real Franka (FCI address)
    cobalt robot --driver franka --robot-host sim --open          # franky-sim instead of an arm

It reuses `cobalt up`'s launcher (cobalt/up.py): the same private redis-server, child processes
stopped together, gateway first. Tokens are required by default here (a real arm must not be driven
by anyone who can reach the port); `--open` is for the simulated arm or a closed bench network.
"""

from __future__ import annotations

import argparse
import os
import secrets
import sys
import time
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("robot", help="run a robot station here: Redis, the gateway and one robot worker")
    p.add_argument("--driver", default="franka", choices=["franka"])
    p.add_argument("--robot-host", required=True, help="the arm's FCI address, or 'sim' for franky-sim")
    p.add_argument("--station", default="franka", help="the station's task name (a pool of one slot)")
    p.add_argument("--host", default="0.0.0.0", help="gateway address (default: every interface)")
    p.add_argument("--port", type=int, default=8765)
    p.add_argument("--camera", default="off", help="off, synthetic, or a V4L2 device such as /dev/video0")
    p.add_argument("--camera-size", default="256x256")
    p.add_argument("--dynamics", type=float, default=0.15, help="franky's relative dynamics factor (0, 1]")
    p.add_argument("--realtime", action="store_true", help="require a real-time kernel (use on a real arm)")
    p.add_argument("--limits", default="", help="JSON object overriding the station's RobotLimits")
    p.add_argument("--open", action="store_true", help="no tokens (simulated arm or a closed network only)")
    p.add_argument("--data-dir", help="where demonstrations are written")


def run(args: argparse.Namespace) -> int:
    from cobalt.up import Platform, port_in_use, start_redis, stop_on_signals, wait_healthy
    from protocol.local import Child, gateway_argv

    probe = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host
    if port_in_use(probe, args.port):
        raise SystemExit(f"port {args.port} is already in use; pick another with --port")
    platform = Platform()
    stop = stop_on_signals()
    try:
        url = start_redis(platform)
        env = dict(os.environ, COBALT_REDIS_URL=url, PYTHONUNBUFFERED="1")
        secret = env.get("COBALT_SECRET") or secrets.token_urlsafe(32)
        env["COBALT_SECRET"] = secret
        if args.data_dir:
            env["COBALT_DATA_DIR"] = str(Path(args.data_dir).resolve())
        robot_host = args.robot_host
        if robot_host == "sim":
            from worker.robot.simulator import start_simulator

            proc, robot_host = start_simulator()
            platform.processes.children.append(Child("simulator", proc))
            print(f"cobalt robot: franky-sim is the arm, at {robot_host}", flush=True)
        py = sys.executable
        worker = [
            py,
            "-m",
            "worker.robot",
            "--station",
            args.station,
            "--driver",
            args.driver,
            "--robot-host",
            robot_host,
            "--camera",
            args.camera,
            "--camera-size",
            args.camera_size,
            "--dynamics",
            str(args.dynamics),
        ]
        if args.realtime:
            worker.append("--realtime")
        if args.limits:
            worker += ["--limits", args.limits]
        platform.spawn("worker-robot", worker, env)  # stopped with SIGINT after the gateway: the arm first
        platform.spawn("gateway", gateway_argv(args.host, args.port, open_mode=args.open), env)
        wait_healthy(f"http://{probe}:{args.port}/healthz", platform, args.station)
        print(
            f"\nThe robot station '{args.station}' is up: open http://<this host>:{args.port}/ on a phone "
            "on the same network",
            flush=True,
        )
        print(f"  driver {args.driver} at {robot_host}; Redis at {url}; docs/robot.md for the safety limits")
        if args.open:
            print("  OPEN MODE: anyone who can reach this port can drive the arm without a token.")
        else:
            from gateway.auth import create_token

            token = create_token(secret, "operator", [args.station], 12 * 3600, time.time())
            print(f"  tokens required; a 12 h operator token:\n  {token}")
        print("  Ctrl-C stops the arm and everything else.\n", flush=True)
        while not stop.is_set():
            if platform.dead():
                print(f"cobalt robot: {', '.join(platform.dead())}; stopping", file=sys.stderr)
                return 1
            time.sleep(0.5)
        return 0
    finally:
        platform.stop()
        print("cobalt robot: stopped", flush=True)

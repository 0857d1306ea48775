"""`python -m worker.robot`: run one robot station (a pool of one slot bound to one arm)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os

from prometheus_client import start_http_server

from protocol.settings import Settings
from worker.robot.camera import open_camera
from worker.robot.limits import RobotLimits
from worker.robot.service import RobotWorker, install_signal_handlers


def limits_from(text: str) -> RobotLimits:
    """RobotLimits with the fields of a JSON object overridden, e.g. '{"max_lin_speed": 0.1}'."""
    fields = json.loads(text) if text else {}
    if not isinstance(fields, dict):
        raise SystemExit("--limits must be a JSON object of RobotLimits fields")
    known = {f.name for f in dataclasses.fields(RobotLimits)}
    unknown = sorted(set(fields) - known)
    if unknown:
        raise SystemExit(f"unknown limits {unknown}; known: {sorted(known)}")
    tuples = {k: tuple(v) for k, v in fields.items() if isinstance(v, list)}
    try:
        return RobotLimits(**{**fields, **tuples})
    except (TypeError, ValueError) as exc:
        raise SystemExit(f"invalid --limits: {exc}") from None


def main(argv: list[str] | None = None) -> None:
    env = os.environ
    parser = argparse.ArgumentParser(prog="python -m worker.robot", description=__doc__)
    parser.add_argument("--station", default=env.get("COBALT_TASK", "franka"), help="the pool's task name")
    parser.add_argument("--region", default=env.get("COBALT_REGION", "local"))
    parser.add_argument("--driver", default="franka", choices=["franka"])
    parser.add_argument(
        "--robot-host", default=env.get("COBALT_ROBOT_HOST", ""), help="the arm's FCI address"
    )
    parser.add_argument(
        "--dynamics",
        type=float,
        default=float(env.get("COBALT_ROBOT_DYNAMICS", "0.15")),
        help="franky's relative dynamics factor (0, 1]",
    )
    parser.add_argument("--realtime", action="store_true", help="require a real-time kernel (a real arm)")
    parser.add_argument(
        "--camera",
        default=env.get("COBALT_CAMERA", "off"),
        help="off, synthetic, or a V4L2 device such as /dev/video0",
    )
    parser.add_argument("--camera-size", default=env.get("COBALT_CAMERA_SIZE", "256x256"), help="WxH")
    parser.add_argument(
        "--limits",
        default=env.get("COBALT_ROBOT_LIMITS", ""),
        help="JSON object overriding RobotLimits fields (workspace, speeds, stale windows)",
    )
    parser.add_argument("--metrics-port", type=int, default=int(env.get("COBALT_METRICS_PORT", "0")))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if not args.robot_host:
        raise SystemExit("--robot-host (or COBALT_ROBOT_HOST) is required: the arm's FCI address")
    limits = limits_from(args.limits)
    from worker.robot.franka import FrankaDriver

    driver = FrankaDriver(args.robot_host, dynamics=args.dynamics, realtime=args.realtime)
    width, _, height = args.camera_size.partition("x")
    camera = open_camera(args.camera, int(width), int(height or width))
    if args.metrics_port:
        start_http_server(args.metrics_port)
    worker = RobotWorker(Settings.from_env(), args.station, args.region, driver, limits, camera)
    install_signal_handlers(worker)
    worker.run()


if __name__ == "__main__":
    main()

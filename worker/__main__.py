"""`python -m worker`: run one teleoperation worker process (N slots of one task)."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os

from protocol.settings import Settings
from worker import health_server
from worker.health import HealthLimits, HealthState
from worker.service import WorkerService, install_signal_handlers


def main(argv: list[str] | None = None) -> None:
    env = os.environ
    parser = argparse.ArgumentParser(prog="python -m worker", description=__doc__)
    parser.add_argument("--task", default=env.get("COBALT_TASK", "lift"))
    parser.add_argument("--region", default=env.get("COBALT_REGION", "local"))
    parser.add_argument("--slots", type=int, default=int(env.get("COBALT_SLOTS", "16")))
    parser.add_argument("--threads", type=int, default=int(env.get("COBALT_THREADS", "2")))
    parser.add_argument(
        "--video",
        default=env.get("COBALT_VIDEO", "off"),
        help="render and encode each slot: off (default), on (the task's quality), 128, 256 or WxH",
    )
    parser.add_argument("--redis", help="Redis URL (default: $COBALT_REDIS_URL)")
    parser.add_argument(
        "--metrics-port",
        type=int,
        default=int(env.get("COBALT_METRICS_PORT", "0")),
        help="serve Prometheus /metrics and the /livez and /readyz probes on this port (0: off)",
    )
    defaults = HealthLimits()
    parser.add_argument(
        "--ready-stale-s",
        type=float,
        default=float(env.get("COBALT_READY_STALE_S", defaults.ready_stale_s)),
        help="/readyz fails after this long without a tick that reached Redis",
    )
    parser.add_argument(
        "--live-stale-s",
        type=float,
        default=float(env.get("COBALT_LIVE_STALE_S", defaults.live_stale_s)),
        help="/livez fails after the tick loop has not advanced for this long (a hung tick)",
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    settings = Settings.from_env()
    if args.redis:
        settings = dataclasses.replace(settings, redis_url=args.redis)
    health = HealthState()
    if args.metrics_port:  # up before the build: a scrape or probe during start gets an answer
        health_server.serve(args.metrics_port, health, HealthLimits(args.ready_stale_s, args.live_stale_s))
    service = WorkerService.build(
        settings, args.task, args.region, args.slots, args.threads, video=args.video, health=health
    )
    install_signal_handlers(service)
    service.run()


if __name__ == "__main__":
    main()

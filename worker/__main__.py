"""`python -m worker`: run one teleoperation worker process (N slots of one task)."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os

from prometheus_client import start_http_server

from protocol.settings import Settings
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
        help="serve Prometheus /metrics on this port (0: off)",
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    settings = Settings.from_env()
    if args.redis:
        settings = dataclasses.replace(settings, redis_url=args.redis)
    if args.metrics_port:
        start_http_server(args.metrics_port)
    service = WorkerService.build(
        settings, args.task, args.region, args.slots, args.threads, video=args.video
    )
    install_signal_handlers(service)
    service.run()


if __name__ == "__main__":
    main()

"""`python -m gateway`: run the client session service."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import logging
import os

from gateway.server import run
from protocol.settings import Settings

# Libraries whose INFO lines (one per ICE candidate pair and check, per session) drown the
# gateway's own; COBALT_LOG_LIBRARIES=1 shows them again.
QUIET_LIBRARIES = ("websockets", "aioice", "aiortc")


def configure_logging(env: dict[str, str] | None = None) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if (os.environ if env is None else env).get("COBALT_LOG_LIBRARIES", "") not in ("1", "true", "yes"):
        for name in QUIET_LIBRARIES:
            logging.getLogger(name).setLevel(logging.WARNING)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m gateway", description=__doc__)
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8765)
    parser.add_argument("--redis", help="Redis URL (default: $COBALT_REDIS_URL)")
    parser.add_argument("--open", action="store_true", help="accept clients without a token")
    args = parser.parse_args(argv)
    configure_logging()
    settings = Settings.from_env()
    overrides = {k: v for k, v in (("redis_url", args.redis), ("open_mode", args.open or None)) if v}
    settings = dataclasses.replace(settings, **overrides)
    try:
        import uvloop

        uvloop.install()
    except ImportError:
        pass
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(run(settings, args.host, args.port))


if __name__ == "__main__":
    main()

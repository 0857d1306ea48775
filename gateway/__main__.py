"""`python -m gateway`: run the client session service."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import logging

from gateway.server import run
from protocol.settings import Settings


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m gateway", description=__doc__)
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8765)
    parser.add_argument("--redis", help="Redis URL (default: $COBALT_REDIS_URL)")
    parser.add_argument("--open", action="store_true", help="accept clients without a token")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    logging.getLogger("websockets").setLevel(logging.WARNING)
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

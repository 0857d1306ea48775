"""The `cobalt` command."""

from __future__ import annotations

import argparse
import os
import sys
import time


def _duration(text: str) -> float:
    units = {"s": 1, "m": 60, "h": 3600, "d": 86400}
    if text and text[-1] in units:
        return float(text[:-1]) * units[text[-1]]
    return float(text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cobalt", description="Cobalt cloud teleoperation platform")
    sub = parser.add_subparsers(dest="command", required=True)

    up = sub.add_parser("up", help="run everything on this machine and print the URL to open")
    up.add_argument("--host", default="127.0.0.1")
    up.add_argument("--port", type=int, default=8765)
    up.add_argument("--min-workers", type=int, default=1, help="worker processes kept running")
    up.add_argument("--max-workers", type=int, default=2, help="most worker processes autoscaling starts")
    up.add_argument("--buffer", type=int, default=0, help="free slots to keep ready (autoscaling)")
    up.add_argument("--scale-down-delay", type=float, default=30.0, help="idle seconds before a worker stops")
    up.add_argument("--slots", type=int, default=16, help="env slots per worker")
    up.add_argument("--video", default="128", help="video size per session: 128, 256 or off")
    up.add_argument("--task", default="lift")
    up.add_argument("--redis", help="use this Redis instead of starting a private one")
    up.add_argument("--secure", action="store_true", help="require tokens (default: open mode)")
    up.add_argument("--data-dir", help="where demonstrations are written")
    up.add_argument("--prometheus", action="store_true",
                    help="also run a local Prometheus scraping every service (Debian's prometheus)")

    token = sub.add_parser("token", help="signed access tokens")
    token_sub = token.add_subparsers(dest="action", required=True)
    create = token_sub.add_parser("create", help="print a token for a user")
    create.add_argument("--user", required=True)
    create.add_argument(
        "--tasks", required=True, help="comma-separated task names the token may drive, or '*' for every task"
    )
    create.add_argument("--ttl", default="24h", help="lifetime, e.g. 30m, 24h, 7d")
    create.add_argument("--secret", help="signing key (default: $COBALT_SECRET)")

    from cobalt import catalog, data, policy

    data.add_parser(sub)
    catalog.add_parser(sub)
    policy.add_parser(sub)

    revoke = token_sub.add_parser("revoke", help="revoke a token, or every token a user holds now")
    which = revoke.add_mutually_exclusive_group(required=True)
    which.add_argument("--token", help="the token to revoke")
    which.add_argument("--jti", help="the token id (jti claim) to revoke")
    which.add_argument("--user", help="revoke every token of this user issued until now")
    revoke.add_argument("--redis", help="Redis URL (default: $COBALT_REDIS_URL)")

    args = parser.parse_args(argv)
    if args.command == "token" and args.action == "revoke":
        return _revoke(args)
    if args.command == "data":
        return data.run(args)
    if args.command == "tasks":
        return catalog.run(args)
    if args.command == "policy":
        return policy.run(args)
    if args.command == "up":
        from cobalt.up import Scaling
        from cobalt.up import up as run_up

        scaling = Scaling(
            args.min_workers, max(args.min_workers, args.max_workers), args.buffer, args.scale_down_delay
        )
        return run_up(
            args.host,
            args.port,
            scaling,
            args.slots,
            args.redis,
            args.task,
            args.secure,
            args.data_dir,
            args.video,
            prometheus=args.prometheus,
        )
    if args.command == "token":
        from gateway.auth import create_token

        secret = args.secret or os.environ.get("COBALT_SECRET", "")
        if not secret:
            print(
                "cobalt token create: set COBALT_SECRET (the gateway's signing key) or pass --secret",
                file=sys.stderr,
            )
            return 2
        tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
        if not tasks:
            print(
                "cobalt token create: --tasks names no task (give task names, or '*' for every task)",
                file=sys.stderr,
            )
            return 2
        print(create_token(secret, args.user, tasks, _duration(args.ttl), time.time()))
        return 0
    return 2


def _revoke(args: argparse.Namespace) -> int:
    """Gateways pick revocations up within seconds and close the sessions they affect."""
    import jwt

    from protocol.bus import connect
    from protocol.keys import REVOKED, REVOKED_USERS
    from protocol.settings import Settings

    client = connect(args.redis or Settings.from_env().redis_url)
    if args.user:
        client.hset(REVOKED_USERS, args.user, time.time())
        print(f"revoked every token of {args.user} issued until now")
        return 0
    jti = args.jti or jwt.decode(args.token, options={"verify_signature": False}).get("jti", "")
    if not jti:
        print("cobalt token revoke: that token has no id (jti)", file=sys.stderr)
        return 2
    client.sadd(REVOKED, jti)
    print(f"revoked token {jti}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

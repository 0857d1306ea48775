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


class _DefaultsShown(argparse.ArgumentDefaultsHelpFormatter):
    """`--help` shows every real default; flags and options without one say nothing."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None or action.default is False or "(default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cobalt", description="Cobalt cloud teleoperation platform")
    sub = parser.add_subparsers(dest="command", required=True)

    defaults = _DefaultsShown
    up = sub.add_parser(
        "up", help="run everything on this machine and print the URL to open", formatter_class=defaults
    )
    up.add_argument("--host", default="127.0.0.1", help="address the gateway listens on")
    up.add_argument("--port", type=int, default=8765, help="the gateway's port (web client, WebSocket)")
    up.add_argument("--min-workers", type=int, default=1, help="worker processes kept running")
    up.add_argument("--max-workers", type=int, default=2, help="most worker processes autoscaling starts")
    up.add_argument("--buffer", type=int, default=0, help="free slots to keep ready (autoscaling)")
    up.add_argument("--scale-down-delay", type=float, default=30.0, help="idle seconds before a worker stops")
    up.add_argument("--slots", type=int, default=16, help="env slots per worker")
    up.add_argument("--video", default="128", help="video size per session: 128, 256 or off")
    up.add_argument("--task", default="lift", help="the task the workers serve")
    up.add_argument("--redis", help="use this Redis URL (default: start a private redis-server)")
    up.add_argument("--secure", action="store_true", help="require tokens (otherwise: open mode)")
    up.add_argument(
        "--data-dir", help="where demonstrations are written (default: $COBALT_DATA_DIR, else ./cobalt-data)"
    )
    up.add_argument(
        "--prometheus",
        action="store_true",
        help="also run a local Prometheus scraping every service (Debian's prometheus)",
    )

    token = sub.add_parser("token", help="signed access tokens")
    token_sub = token.add_subparsers(dest="action", required=True)
    create = token_sub.add_parser("create", help="print a token for a user", formatter_class=defaults)
    create.add_argument("--user", required=True)
    create.add_argument(
        "--tasks", required=True, help="comma-separated task names the token may drive, or '*' for every task"
    )
    create.add_argument("--ttl", default="24h", help="lifetime, e.g. 30m, 24h, 7d")
    create.add_argument(
        "--secret", help="signing key (default: $COBALT_SECRET, else the running `cobalt up --secure`'s)"
    )
    create.add_argument(
        "--url", metavar="BASE", help="also print the web client's join link, e.g. http://host:8765/"
    )

    from cobalt import catalog, data, policy, robot, study

    data.add_parser(sub)
    catalog.add_parser(sub)
    policy.add_parser(sub)
    robot.add_parser(sub)
    study.add_parser(sub)

    revoke = token_sub.add_parser("revoke", help="revoke a token, or every token a user holds now")
    which = revoke.add_mutually_exclusive_group(required=True)
    which.add_argument("--token", help="the token to revoke")
    which.add_argument("--jti", help="the token id (jti claim) to revoke")
    which.add_argument("--user", help="revoke every token of this user issued until now")
    revoke.add_argument(
        "--redis", help="Redis URL (default: $COBALT_REDIS_URL, else the running `cobalt up`'s)"
    )

    args = parser.parse_args(argv)
    if args.command == "token" and args.action == "revoke":
        return _revoke(args)
    if args.command == "data":
        return data.run(args)
    if args.command == "tasks":
        return catalog.run(args)
    if args.command == "policy":
        return policy.run(args)
    if args.command == "robot":
        return robot.run(args)
    if args.command == "study":
        return study.run(args)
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

        secret = args.secret or os.environ.get("COBALT_SECRET", "") or _running_secret()
        if not secret:
            print(
                "cobalt token create: set COBALT_SECRET (the gateway's signing key), pass --secret, "
                "or run it beside a `cobalt up --secure`",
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
        token = create_token(secret, args.user, tasks, _duration(args.ttl), time.time())
        print(token)
        if args.url:
            from cobalt.up import join_link

            print(f"join link: {join_link(args.url, token)}")
        return 0
    return 2


def _revoke(args: argparse.Namespace) -> int:
    """Gateways pick revocations up within seconds and close the sessions they affect."""
    import jwt
    import redis

    from cobalt.state import NoPlatform, redis_url
    from protocol.bus import connect
    from protocol.keys import REVOKED, REVOKED_USERS

    try:
        url = redis_url(args.redis)
    except NoPlatform as exc:
        print(f"cobalt token revoke: {exc}", file=sys.stderr)
        return 2
    try:
        jti = args.jti or (
            jwt.decode(args.token, options={"verify_signature": False}).get("jti", "") if args.token else ""
        )
    except jwt.InvalidTokenError as exc:
        print(f"cobalt token revoke: not a token: {exc}", file=sys.stderr)
        return 2
    if not args.user and not jti:
        print("cobalt token revoke: that token has no id (jti)", file=sys.stderr)
        return 2
    client = connect(url, socket_connect_timeout=3, socket_timeout=3)  # Redis Cluster URLs too
    try:
        if args.user:
            client.hset(REVOKED_USERS, args.user, time.time())
        else:
            client.sadd(REVOKED, jti)
    except redis.RedisError as exc:
        print(f"cobalt token revoke: cannot reach Redis at {url}: {exc}", file=sys.stderr)
        return 1
    print(f"revoked every token of {args.user} issued until now" if args.user else f"revoked token {jti}")
    return 0


def _running_secret() -> str:
    """The signing key of the one running `cobalt up --secure` that generated its own, if any."""
    from cobalt.state import NoPlatform, the_running

    try:
        return the_running().secret
    except NoPlatform:
        return ""


if __name__ == "__main__":
    sys.exit(main())

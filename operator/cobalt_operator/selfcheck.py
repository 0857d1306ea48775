"""`helm test`'s platform check: Redis answers, and each pool has the workers it must keep registered.

`python -m cobalt_operator.selfcheck --pool lift:eu:1 ...` (task:region:minWorkers per pool; the chart
passes its pools) prints one line per check, so `helm test --logs` shows what failed and why, and
exits 1 if any check still fails at the deadline (workers may still be starting: it retries until
then). It reads only Redis (COBALT_REDIS_URL, COBALT_REDIS_PASSWORD; a Redis Cluster too), never the
Kubernetes API: the test pod holds no token.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import redis

from protocol.bus import connect
from protocol.keys import PoolKeys
from protocol.registry import PoolStatus, Registry


@dataclass(frozen=True)
class PoolCheck:
    task: str
    region: str
    min_workers: int

    @classmethod
    def parse(cls, text: str) -> PoolCheck:
        parts = text.split(":")
        if len(parts) != 3 or not parts[2].isdigit():
            raise argparse.ArgumentTypeError(f"--pool takes task:region:minWorkers, got {text!r}")
        return cls(parts[0], parts[1], int(parts[2]))


def judge(check: PoolCheck, status: PoolStatus) -> tuple[bool, str]:
    """Pure: is this pool's registry what the pool promises? (A pool with minWorkers 0 may be empty.)"""
    alive = [w for w in status.workers if w.alive]
    slots = sum(w.slots for w in alive)
    ok = len(alive) >= check.min_workers
    verdict = "ok" if ok else f"FAIL: fewer than minWorkers={check.min_workers}"
    line = (
        f"pool {check.task}:{check.region}: {len(alive)} worker(s) registered, {slots} slots, "
        f"{status.used} used, {status.queued} queued: {verdict}"
    )
    return ok, line


def run(
    url: str,
    checks: Sequence[PoolCheck],
    timeout_s: float,
    say: Callable[[str], None] = print,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> bool:
    deadline = clock() + timeout_s
    while True:
        lines: list[str] = []
        ok = True
        try:
            client = connect(url, socket_timeout=5.0, socket_connect_timeout=5.0)
            client.ping()
            lines.append(f"redis {_safe(url)}: reachable")
            registry = Registry(client)
            for check in checks:
                good, line = judge(check, registry.status(PoolKeys(check.task, check.region)))
                ok &= good
                lines.append(line)
        except redis.RedisError as exc:
            ok = False
            lines.append(f"redis {_safe(url)}: FAIL: unreachable ({type(exc).__name__}: {exc})")
        if ok or clock() >= deadline:
            for line in lines:
                say(line)
            say("all checks passed" if ok else "checks failed")
            return ok
        sleep(2.0)


def _safe(url: str) -> str:
    """The URL without a password in it (logs are read by people who must not learn it)."""
    scheme, sep, rest = url.partition("://")
    if "@" in rest:
        rest = "***@" + rest.split("@", 1)[1]
    return f"{scheme}{sep}{rest}"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cobalt_operator.selfcheck", description=__doc__)
    parser.add_argument("--pool", action="append", type=PoolCheck.parse, default=[], dest="pools")
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds to retry failing checks")
    parser.add_argument("--redis", default=os.environ.get("COBALT_REDIS_URL", "redis://127.0.0.1:6379/0"))
    args = parser.parse_args(argv)
    return 0 if run(args.redis, args.pools, args.timeout) else 1


if __name__ == "__main__":
    sys.exit(main())

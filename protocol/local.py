"""Running the bus on one machine: a free loopback port and a private, non-persistent redis-server.

`cobalt up`, `loadtest`, the benchmarks and the tests all start Redis the same way.
"""

from __future__ import annotations

import shutil
import socket

REDIS_MISSING = (
    "redis-server was not found on PATH. Install it (Debian/Ubuntu: `sudo apt-get install redis-server`; "
    "`make up` and `make test` do this for you) or point Cobalt at a running server with a Redis URL."
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def redis_server_argv(port: int, directory: str, bind: str = "127.0.0.1") -> list[str]:
    """argv of a foreground redis-server that keeps nothing on disk (the bus holds live state only)."""
    exe = shutil.which("redis-server")
    if exe is None:
        raise FileNotFoundError(REDIS_MISSING)
    return [
        exe,
        "--port",
        str(port),
        "--bind",
        bind,
        "--save",
        "",
        "--appendonly",
        "no",
        "--dir",
        directory,
        "--daemonize",
        "no",
        "--loglevel",
        "warning",
    ]

"""Running the platform on one machine: free loopback ports, a private non-persistent redis-server,
the worker and gateway commands, and the child processes stopped in a safe order.

`cobalt up`, `loadtest`, the benchmarks and the integration tests all launch through this module.
"""

from __future__ import annotations

import contextlib
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from protocol.settings import Settings

REDIS_MISSING = (
    "redis-server was not found on PATH. Install it (Debian/Ubuntu: `sudo apt-get install redis-server`; "
    "`make up` and `make test` do this for you) or point Cobalt at a running server with a Redis URL."
)


_PORT_RANGE = Path("/proc/sys/net/ipv4/ip_local_port_range")
_LOWEST = 10_000  # free_port's ports lie between this and the kernel's ephemeral range
_handed_out: set[int] = set()


def _ephemeral_low() -> int:
    """The first port of the kernel's ephemeral range (Linux default 32768)."""
    try:
        return int(_PORT_RANGE.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_port() -> int:
    """A loopback port free now, for a service this process is about to start on it.

    Drawn below the kernel's ephemeral range when there is room: a port from bind(0) is an ephemeral
    one, and between its release here and the service's own bind (a worker imports for a second
    or two first), any outgoing connection on the machine (a worker's Redis client, a load test's
    websockets) may be given that port, and the service exits with EADDRINUSE: a start-up failure
    that grows with the number of processes started. A port below the range is never given to an
    outgoing connection. A port handed out once by this process is not handed out again."""
    low = _ephemeral_low()
    rng = random.SystemRandom()
    for _ in range(200 if low - _LOWEST >= 1000 else 0):
        port = rng.randrange(_LOWEST, low)
        if port in _handed_out:
            continue
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:  # in use (or lingering): try another
                continue
        _handed_out.add(port)
        return port
    while True:  # no room below the range (or all tried in use): the kernel's choice
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = int(s.getsockname()[1])
        if port not in _handed_out:
            _handed_out.add(port)
            return port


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


# ---------------------------------------------------------------- the platform's processes
# `cobalt up`, loadtest's local platform, the integration tests and the benchmarks start the same
# commands and stop them in the same order, through these.


def worker_argv(
    task: str,
    region: str = "local",
    slots: int = 16,
    threads: int | None = None,
    video: str | None = None,
    metrics_port: int = 0,
    extra: Sequence[str] = (),
) -> list[str]:
    """`python -m worker` for one process of `slots` slots of `task` in `region`.

    threads and video left None: the worker's own default (COBALT_THREADS, COBALT_VIDEO or built in).
    """
    argv = [sys.executable, "-m", "worker", "--task", task, "--region", region, "--slots", str(slots)]
    if threads is not None:
        argv += ["--threads", str(threads)]
    if video is not None:
        argv += ["--video", video]
    if metrics_port:
        argv += ["--metrics-port", str(metrics_port)]
    return [*argv, *extra]


def gateway_argv(host: str, port: int, open_mode: bool) -> list[str]:
    """`python -m gateway` on host:port (open mode: no tokens, local demos and tests)."""
    argv = [sys.executable, "-m", "gateway", "--host", host, "--port", str(port)]
    return [*argv, "--open"] if open_mode else argv


@dataclass
class Child:
    name: str  # redis | gateway... | worker...
    proc: subprocess.Popen[bytes]
    log: Path | None = None
    env: Mapping[str, str] = field(default_factory=dict)  # what it was started with


GATEWAY_CLOSE_S = 10.0  # the gateway's close timeout: how long it waits for a client's close
GATEWAY_EXIT_MARGIN_S = 5.0


def gateway_stop_s(env: Mapping[str, str]) -> float:
    """How long a SIGTERMed gateway started with `env` may take before it is killed: its shutdown
    grace (clients get that long to leave), one close timeout for the clients that do not answer
    (closed all at once), and a margin to release the sessions. Killed sooner, it would leave them
    claimed until their leases expire, and the workers would be stopped with them still held."""
    return Settings.from_env(dict(env)).shutdown_grace_s + GATEWAY_CLOSE_S + GATEWAY_EXIT_MARGIN_S


@dataclass
class Processes:
    """The child processes of a local platform, stopped in the order that loses nothing.

    Gateways go first (SIGTERM: they tell their clients and release every session while Redis is
    still up), then workers with SIGINT (stop now: their sessions were released, their episodes are
    finalized; SIGTERM would make them drain), then the rest (Redis). What has not exited in time is
    killed: a gateway after `gateway_stop_s` (its grace for clients to leave, and then some), the
    others after `timeout` seconds.
    """

    children: list[Child] = field(default_factory=list)

    def spawn(
        self,
        name: str,
        argv: list[str],
        env: Mapping[str, str],
        log: Path | None = None,
        cwd: str | None = None,
    ) -> subprocess.Popen[bytes]:
        if log is None:
            proc = subprocess.Popen(argv, env=dict(env), cwd=cwd, start_new_session=True)
        else:
            with log.open("wb") as fh:
                proc = subprocess.Popen(
                    argv, env=dict(env), cwd=cwd, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True
                )
        self.children.append(Child(name, proc, log, dict(env)))
        return proc

    def named(self, prefix: str) -> list[Child]:
        return [c for c in self.children if c.name.startswith(prefix)]

    def dead(self) -> list[str]:
        return [f"{c.name} (exit {c.proc.returncode})" for c in self.children if c.proc.poll() is not None]

    def stop_gateways(self, timeout: float | None = None) -> None:
        """SIGTERM every gateway; each is killed only after `timeout` s (default: `gateway_stop_s`)."""
        gateways = self.named("gateway")
        wait = max((gateway_stop_s(g.env) for g in gateways), default=0.0) if timeout is None else timeout
        self._stop(gateways, signal.SIGTERM, wait)

    def stop(self, timeout: float = 10.0) -> None:
        """Gateways first (each within `gateway_stop_s`), then workers and the rest within `timeout`."""
        self.stop_gateways()
        self._stop(self.named("worker"), signal.SIGINT, timeout)
        self._stop(list(reversed(self.children)), signal.SIGTERM, timeout)
        self.children.clear()

    def stop_named(self, prefix: str, sig: signal.Signals = signal.SIGINT, timeout: float = 10.0) -> None:
        """Stop the children whose names start with `prefix` (killed if not gone after `timeout` s) and
        forget them, the rest running on (a test restarting one worker)."""
        children = self.named(prefix)
        self._stop(children, sig, timeout)
        for c in children:
            self.children.remove(c)

    def remove(self, child: Child) -> None:
        self.children.remove(child)

    @staticmethod
    def _stop(children: list[Child], sig: signal.Signals, timeout: float) -> None:
        for c in children:
            if c.proc.poll() is None:
                with contextlib.suppress(OSError):
                    os.kill(c.proc.pid, signal.SIGCONT)  # a stopped process cannot handle a signal
                    c.proc.send_signal(sig)
        deadline = time.monotonic() + timeout
        for c in children:
            try:
                c.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait()


def start_redis(processes: Processes, directory: str, timeout: float = 10.0) -> str:
    """A private redis-server (see `redis_server_argv`) as a child; returns its URL once it answers."""
    port = free_port()
    processes.spawn("redis", redis_server_argv(port, directory), os.environ)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=1) as s:
            s.sendall(b"PING\r\n")
            if s.recv(16).startswith(b"+PONG"):
                return f"redis://127.0.0.1:{port}/0"
        time.sleep(0.05)
    raise RuntimeError(f"redis-server on port {port} did not answer within {timeout:.0f} s")

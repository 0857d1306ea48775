"""`cobalt up`: the whole platform on one machine — Redis, the gateway and workers as child processes."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

import redis

from cobalt.monitor import UpMonitor
from cobalt.state import UpState, publish, withdraw
from cobalt_operator.local import LocalWorkerPool
from protocol import local
from protocol.keys import PoolKeys
from protocol.local import Processes, gateway_argv, worker_argv


def join_link(base: str, token: str) -> str:
    """The web client's URL that connects with this token. It rides in the fragment (`#token=`), which
    browsers never send to a server, so it stays out of access logs and proxies."""
    return f"{base.rstrip('/')}/#token={quote(token)}"


def port_in_use(host: str, port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex((host, port)) == 0


@dataclass
class Platform:
    """Child processes of one `cobalt up` (protocol.local.Processes) and its local worker pools."""

    processes: Processes = field(default_factory=Processes)
    pools: list[LocalWorkerPool] = field(default_factory=list)
    tmpdir: str = ""
    closers: list[Callable[[], None]] = field(default_factory=list)  # e.g. the local Prometheus
    on_stop: list[Callable[[], None]] = field(default_factory=list)  # before anything stops (state file)

    def spawn(self, name: str, argv: list[str], env: dict[str, str]) -> subprocess.Popen[bytes]:
        return self.processes.spawn(name, argv, env)

    def stop(self, timeout: float = 10.0) -> None:
        for hook in self.on_stop:  # first: no command may find a platform that is going away
            hook()
        self.on_stop.clear()
        self.processes.stop_gateways()  # first: they release their sessions while Redis is up
        for pool in self.pools:
            pool.stop_all()
        self.pools.clear()
        self.processes.stop(timeout)
        for close in self.closers:
            close()
        self.closers.clear()
        if self.tmpdir:
            shutil.rmtree(self.tmpdir, ignore_errors=True)

    def dead(self) -> list[str]:
        return self.processes.dead()


def start_redis(platform: Platform) -> str:
    platform.tmpdir = tempfile.mkdtemp(prefix="cobalt-up-")
    try:
        return local.start_redis(platform.processes, platform.tmpdir)
    except FileNotFoundError as exc:
        raise SystemExit(str(exc)) from None
    except RuntimeError:
        raise SystemExit("redis-server did not start; see its output above") from None


def serves(health_body: bytes, task: str) -> bool:
    """Does the gateway's /healthz body list `task` (a worker of it registered its catalog entry)?"""
    try:
        health = json.loads(health_body)
    except ValueError:
        return False
    return isinstance(health, dict) and task in health.get("tasks", [])


def wait_healthy(url: str, platform: Platform, task: str, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if platform.dead():
            raise SystemExit(f"a service exited during start-up: {', '.join(platform.dead())}")
        try:
            with urllib.request.urlopen(url, timeout=1) as resp:
                if resp.status == 200 and serves(resp.read(), task):
                    return
        except OSError:
            pass
        time.sleep(0.2)
    raise SystemExit(f"the platform did not become healthy at {url} within {timeout:.0f} s")


@dataclass(frozen=True)
class Scaling:
    """Local autoscaling: the operator's policy applied to worker processes on this machine."""

    min_workers: int = 1
    max_workers: int = 2
    buffer: int = 0
    scale_down_delay_s: float = 30.0


def stop_on_signals() -> threading.Event:
    """SIGINT and SIGTERM ask a foreground platform (`cobalt up`, `cobalt robot`) to stop cleanly:
    the returned event is set, and the caller's loop stops its children in order."""
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    return stop


def up(
    host: str,
    port: int,
    scaling: Scaling,
    slots: int,
    redis_url: str | None,
    task: str,
    secure: bool,
    data_dir: str | None,
    video: str = "off",
    prometheus: bool = False,
) -> int:
    if port_in_use(host, port):
        raise SystemExit(f"port {port} on {host} is already in use; pick another with --port")
    platform = Platform()
    stop = stop_on_signals()
    try:
        url = redis_url or start_redis(platform)
        env = dict(os.environ, COBALT_REDIS_URL=url, PYTHONUNBUFFERED="1")
        generated = not env.get("COBALT_SECRET")
        secret = env.get("COBALT_SECRET") or secrets.token_urlsafe(32)
        env["COBALT_SECRET"] = secret
        # Absolute, so what is printed is where the workers write, whatever their working directory.
        demos_dir = Path(data_dir or env.get("COBALT_DATA_DIR") or "cobalt-data").resolve()
        env["COBALT_DATA_DIR"] = str(demos_dir)
        env.setdefault("COBALT_RUN", time.strftime("%Y%m%d", time.gmtime()))
        argv = worker_argv(task, "local", slots, video=video)
        monitor = UpMonitor() if prometheus else None
        pool = LocalWorkerPool(
            PoolKeys(task, "local"),
            redis.Redis.from_url(url),
            (lambda: monitor.spawn_worker(argv, env))
            if monitor
            else lambda: subprocess.Popen(argv, env=env, start_new_session=True),
            slots_per_worker=slots,
            min_workers=scaling.min_workers,
            max_workers=scaling.max_workers,
            buffer=scaling.buffer,
            scale_down_delay_s=scaling.scale_down_delay_s,
        )
        platform.pools.append(pool)
        pool.tick(time.monotonic())
        platform.spawn("gateway", gateway_argv(host, port, open_mode=not secure), env)
        wait_healthy(f"http://{host}:{port}/healthz", platform, task)
        base = f"http://{host}:{port}/"
        state_files = publish(
            UpState(os.getpid(), url, base, str(demos_dir), secure, secret if secure and generated else "")
        )
        platform.on_stop.append(lambda: withdraw(state_files))
        print(f"\nCobalt is up: open {base} in a browser", flush=True)
        print(
            f"  task '{task}': {scaling.min_workers}..{scaling.max_workers} worker(s) x {slots} slots "
            f"(local autoscaling, scale-down after {scaling.scale_down_delay_s:.0f} s idle); Redis at {url}"
        )
        print(f"  demos go to {demos_dir / (task + '-' + env['COBALT_RUN'] + '.hdf5')}")
        print(f"  other commands find this platform by themselves ({state_files[0]}), or with")
        print(f"    export COBALT_REDIS_URL={url}")
        if secure:
            from gateway.auth import create_token

            token = create_token(secret, "demo", [task], 24 * 3600, time.time())
            print(f"  tokens required; join as 'demo' for 24 h with this link:\n  {join_link(base, token)}")
            print("  more: cobalt token create --user NAME --tasks " + task + f" --url {base}")
        else:
            print("  OPEN MODE: anyone who can reach this port can drive without a token (local demo).")
        if monitor is not None:
            scrape_host = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
            monitor.start(f"{scrape_host}:{port}")
            platform.closers.append(monitor.stop)
            print(f"  Prometheus at {monitor.url}/ (alerts: {monitor.url}/alerts)")
        print("  Ctrl-C stops everything.\n", flush=True)
        last = pool.last
        while not stop.is_set():
            if platform.dead():
                print(f"cobalt up: {', '.join(platform.dead())}; stopping", file=sys.stderr)
                return 1
            decision = pool.tick(time.monotonic())
            if monitor is not None:
                monitor.sync()
            if last is None or decision.replicas != last.replicas:
                print(
                    f"cobalt up: {decision.reason}: {decision.replicas} worker(s) ({decision.busy} busy)",
                    flush=True,
                )
            last = decision
            time.sleep(1.0)
        return 0
    finally:
        platform.stop()
        print("cobalt up: stopped", flush=True)

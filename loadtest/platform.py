"""A local platform for one run: redis-server, workers and a gateway as child processes.

loadtest talks to the platform over the wire only (import-linter keeps it off worker/gateway/cobalt),
so it launches the documented commands through protocol.local (the launcher `cobalt up` and the
integration tests use too), plus what a run reads from outside: /metrics, Redis INFO, and /proc
(CPU time, peak RSS = VmHWM). Everything binds to 127.0.0.1.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path
from typing import NoReturn

import redis

from loadtest import prom
from protocol.keys import PoolKeys
from protocol.local import Processes, free_port, gateway_argv, redis_server_argv, worker_argv
from protocol.registry import Registry

CLK_TCK = os.sysconf("SC_CLK_TCK")


def _children(pid: int) -> list[int]:
    """Live child processes of pid (every thread's), e.g. a worker's demo-writing process."""
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue
    return out


DEMO_WRITER = "worker.demo_writer"  # the module a worker's demo-writing child runs


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def proc_cpu_s(pid: int) -> float:
    """utime + stime of a live process and its descendants, seconds (threads, live children and
    reaped ones included): a service's CPU is the CPU of all its processes."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    total = sum(int(f) for f in fields[11:15]) / CLK_TCK  # utime stime cutime cstime
    for child in _children(pid):
        try:
            total += proc_cpu_s(child)
        except OSError:
            continue  # exited meanwhile (its time moves to our cutime)
    return total


def proc_peak_rss(pid: int) -> int:
    """Peak resident set (VmHWM) of a live process plus its live descendants' peaks, bytes."""
    peak = 0
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            peak = int(line.split()[1]) * 1024
    for child in _children(pid):
        try:
            peak += proc_peak_rss(child)
        except OSError:
            continue
    return peak


def scrape(url: str, timeout: float = 2.0) -> prom.Scrape | None:
    try:
        with urllib.request.urlopen(url, timeout=timeout) as resp:
            return prom.parse(resp.read().decode())
    except OSError:
        return None


def gpu_peak_vram() -> dict[int, int] | None:
    """Used GPU memory per pid via nvidia-smi (bytes); None where there is no NVIDIA GPU."""
    exe = shutil.which("nvidia-smi")
    if exe is None:
        return None
    try:
        out = subprocess.run(
            [exe, "--query-compute-apps=pid,used_memory", "--format=csv,noheader,nounits"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    usage: dict[int, int] = {}
    for line in out.strip().splitlines():
        pid, mem = (x.strip() for x in line.split(","))
        usage[int(pid)] = int(mem) * 1024 * 1024
    return usage


@dataclass
class Service:
    name: str  # redis | gateway | worker-<i>
    proc: subprocess.Popen[bytes]
    metrics_url: str = ""
    log: Path | None = None


@dataclass
class LocalPlatform:
    """Redis, W workers of K slots and one gateway; stopped together, logs kept in a temp dir."""

    workers: int = 1
    slots: int = 16
    threads: int = 2
    task: str = "lift"
    region: str = "local"
    video: str = "off"
    record: bool = False
    extra_worker_args: list[str] = field(default_factory=list)
    # A folder holding other `gateway` and `protocol` packages (e.g. `git archive main`): the gateway
    # runs from there (its cwd comes first on sys.path), to compare two versions on one machine.
    gateway_source: str = ""
    worker_source: str = ""  # likewise for the workers (`loadtest --source`): a before/after of the services
    services: list[Service] = field(default_factory=list)
    tmpdir: str = ""
    redis_url: str = ""
    gateway_port: int = 0
    vram_peak: dict[str, int] = field(default_factory=dict)
    processes: Processes = field(default_factory=Processes)
    _env: dict[str, str] = field(default_factory=dict)
    _redis_argv: list[str] = field(default_factory=list)

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.gateway_port}/ws"

    @property
    def pool(self) -> PoolKeys:
        return PoolKeys(self.task, self.region)

    def _spawn(
        self, name: str, argv: list[str], env: dict[str, str], metrics_url: str = "", cwd: str | None = None
    ) -> Service:
        log = Path(self.tmpdir) / f"{name}.log"
        proc = self.processes.spawn(name, argv, env, log=log, cwd=cwd)
        svc = Service(name, proc, metrics_url, log)
        self.services.append(svc)
        return svc

    def start(self, timeout: float = 90.0) -> LocalPlatform:
        self.tmpdir = tempfile.mkdtemp(prefix="cobalt-loadtest-")
        port = free_port()
        try:
            argv = redis_server_argv(port, self.tmpdir)
        except FileNotFoundError as exc:
            raise SystemExit(f"{exc} (or pass --url)") from None
        self._redis_argv = argv
        self._spawn("redis", argv, dict(os.environ))
        self.redis_url = f"redis://127.0.0.1:{port}/0"
        r = redis.Redis.from_url(self.redis_url)
        self._wait(lambda: _pings(r), 10, "redis-server did not start")
        env = dict(
            os.environ,
            COBALT_REDIS_URL=self.redis_url,
            PYTHONUNBUFFERED="1",
            COBALT_RECORD="1" if self.record else "0",
            COBALT_DATA_DIR=str(Path(self.tmpdir) / "data"),
            COBALT_RUN="loadtest",
        )
        env.setdefault("MUJOCO_GL", "egl")
        self._env = env
        for _ in range(self.workers):
            self.spawn_worker()
        self.gateway_port = free_port()
        self._spawn(
            "gateway",
            gateway_argv("127.0.0.1", self.gateway_port, open_mode=True),
            env,
            f"http://127.0.0.1:{self.gateway_port}/metrics",
            cwd=self.gateway_source or None,
        )
        registry = Registry(r)

        def ready() -> bool:
            alive = sum(w.alive for w in registry.status(self.pool).workers)
            return alive >= self.workers and _healthy(  # no workers yet: the task is not listed yet
                f"http://127.0.0.1:{self.gateway_port}/healthz", self.task if self.workers else ""
            )

        self._wait(ready, timeout, "the platform did not become ready")
        return self

    def spawn_worker(self) -> subprocess.Popen[bytes]:
        """Start one more worker (`python -m worker`) with its own /metrics port; also what an
        autoscaler outside this package calls to grow the platform (see cobalt.promstack)."""
        i = len(self.by_prefix("worker-"))
        mport = free_port()
        video = None if self.video == "off" else self.video
        argv = worker_argv(
            self.task, self.region, self.slots, self.threads, video, mport, self.extra_worker_args
        )
        url = f"http://127.0.0.1:{mport}/metrics"
        return self._spawn(f"worker-{i}", argv, self._env, url, cwd=self.worker_source or None).proc

    def _wait(self, check: object, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            dead = self.dead()
            if dead:
                self._start_failed(f"{what}: {', '.join(dead)} exited", dead_only=True)
            try:
                if check():  # type: ignore[operator]
                    return
            except (redis.RedisError, OSError):
                pass
            time.sleep(0.1)
        self._start_failed(f"{what} within {timeout:.0f} s", dead_only=False)

    def _start_failed(self, why: str, dead_only: bool) -> NoReturn:
        """Stop what started and raise, with what the (dead) processes last logged: their logs go
        with the temp dir."""
        shown = [s for s in self.services if not dead_only or s.proc.poll() is not None]
        tails = [f"--- {s.name}: {_tail(s.log, 6 if dead_only else 2)}" for s in shown]
        self.stop()
        raise PlatformStartError(why + "\n" + "\n".join(tails))

    def by_prefix(self, prefix: str) -> list[Service]:
        return [s for s in self.services if s.name.startswith(prefix)]

    def dead(self) -> list[str]:
        return [f"{s.name} (exit {s.proc.returncode})" for s in self.services if s.proc.poll() is not None]

    def cpu_s(self) -> dict[str, float]:
        """CPU seconds of each service (all its processes), and, as `<service>:demo_writer`, the part
        of it its demo-writing child spent (worker/demo_writer.py: the worker's CPU it is)."""
        out = {}
        for s in self.services:
            try:
                out[s.name] = proc_cpu_s(s.proc.pid)
                writers = [c for c in _children(s.proc.pid) if DEMO_WRITER in _cmdline(c)]
                if writers:
                    out[f"{s.name}:demo_writer"] = sum(proc_cpu_s(c) for c in writers)
            except OSError:
                out[s.name] = float("nan")
        return out

    def peak_rss(self) -> dict[str, int]:
        out = {}
        for s in self.services:
            try:
                out[s.name] = proc_peak_rss(s.proc.pid)
            except OSError:
                out[s.name] = 0
        return out

    def sample_vram(self) -> None:
        """Track each service's peak GPU memory (call now and then during a run)."""
        usage = gpu_peak_vram()
        if usage is None:
            return
        for s in self.services:
            self.vram_peak[s.name] = max(self.vram_peak.get(s.name, 0), usage.get(s.proc.pid, 0))

    def scrape_workers(self) -> dict[str, prom.Scrape | None]:
        return {s.name: scrape(s.metrics_url) for s in self.by_prefix("worker-")}

    def scrape_gateway(self) -> prom.Scrape | None:
        return scrape(self.by_prefix("gateway")[0].metrics_url)

    def redis_info(self) -> dict[str, float]:
        info = redis.Redis.from_url(self.redis_url).info("stats")
        keys = ("total_commands_processed", "total_net_input_bytes", "total_net_output_bytes")
        return {k: float(info.get(k, 0)) for k in keys}

    def signal_worker(self, index: int, sig: signal.Signals) -> int:
        """SIGSTOP/SIGCONT (slow a worker from outside) or SIGKILL (chaos) one worker; returns its pid."""
        svc = self.by_prefix("worker-")[index]
        os.kill(svc.proc.pid, sig)
        return svc.proc.pid

    def restart_redis(self) -> None:
        """Chaos: stop Redis (its data is gone: no persistence) and start it again on the same port."""
        old = self.by_prefix("redis")[0]
        old.proc.terminate()
        old.proc.wait(10)
        self.services.remove(old)
        self.processes.children = [c for c in self.processes.children if c.proc is not old.proc]
        self._spawn("redis", self._redis_argv, dict(os.environ))
        client = redis.Redis.from_url(self.redis_url)
        self._wait(lambda: _pings(client), 10, "redis-server did not restart")

    def stop(self, timeout: float = 10.0) -> None:
        self.processes.stop(timeout)  # gateway first, then workers (SIGINT: now), then Redis
        self.services.clear()
        if self.tmpdir and not os.environ.get("LOADTEST_KEEP_LOGS"):
            shutil.rmtree(self.tmpdir, ignore_errors=True)

    def __enter__(self) -> LocalPlatform:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class PlatformStartError(SystemExit):
    """The local platform could not start (a process exited, or it was not ready in time). A
    SystemExit, so the CLI ends with its message; a step search catches it as a failed step (e.g.
    the per-session baseline running out of memory at its next count)."""


def _tail(log: Path | None, lines: int = 6) -> str:
    try:
        text = log.read_text(errors="replace") if log is not None else ""
    except OSError:
        return "(no log)"
    return " | ".join(text.strip().splitlines()[-lines:]) or "(empty log)"


def _pings(r: redis.Redis) -> bool:
    return bool(r.ping())


def _healthy(url: str, task: str) -> bool:
    with urllib.request.urlopen(url, timeout=1) as resp:
        return resp.status == 200 and task.encode() in resp.read()

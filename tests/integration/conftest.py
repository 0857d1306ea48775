"""Real processes for integration tests: gateway and workers started as `python -m ...` children."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import subprocess
import tempfile
import time
import urllib.request
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import pytest
import redis
import websockets

from protocol.local import Processes, free_port, gateway_argv, worker_argv
from tests.conftest import RedisServer

T = TypeVar("T")

SECRET = "test-secret-not-for-production"
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@dataclass
class Platform:
    redis_url: str
    port: int
    env: dict[str, str]
    procs: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)
    processes: Processes = field(default_factory=Processes)  # the launcher `cobalt up` uses too

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws"

    @property
    def http_url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start_worker(
        self,
        name: str,
        slots: int,
        task: str = "lift",
        region: str = "local",
        extra_env: dict[str, str] | None = None,
    ) -> subprocess.Popen[bytes]:
        env = {**self.env, **(extra_env or {})}
        proc = self.processes.spawn(
            f"worker {name}", worker_argv(task, region, slots, threads=1), env, cwd=ROOT
        )
        self.procs[name] = proc
        return proc

    def start_gateway(
        self,
        name: str = "gateway",
        port: int | None = None,
        open_mode: bool = True,
        extra_env: dict[str, str] | None = None,
    ) -> int:
        port = port or self.port
        argv = gateway_argv("127.0.0.1", port, open_mode)
        env = {**self.env, **(extra_env or {})}
        self.procs[name] = self.processes.spawn(f"gateway {name}", argv, env, cwd=ROOT)
        wait_for(lambda: _healthy(f"http://127.0.0.1:{port}/healthz"), 30, f"{name} healthy")
        return port

    def start_basic(self, slots: int) -> subprocess.Popen[bytes]:
        """One worker "w" of `slots` slots, registered, and the open gateway: most tests' platform."""
        worker = self.start_worker("w", slots)
        self.wait_workers(1)
        self.start_gateway()
        return worker

    def wait_workers(
        self, count: int, task: str = "lift", region: str = "local", timeout: float = 60
    ) -> None:
        from protocol.bus import connect
        from protocol.keys import PoolKeys
        from protocol.registry import Registry

        reg = Registry(connect(self.redis_url))
        pool = PoolKeys(task, region)
        wait_for(
            lambda: sum(w.alive for w in reg.status(pool).workers) >= count,
            timeout,
            f"{count} worker(s) registered",
        )

    def stop(self) -> None:
        self.processes.stop(10)  # gateways, then workers (SIGINT: stop now), then the rest


def _healthy(url: str) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=1) as resp:
            return resp.status == 200
    except OSError:
        return False


def wait_for(cond: Callable[[], Any], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


_databases = iter(range(1, RedisServer.DATABASES))  # 0 is the fixtures' shared one


def demo_of(data_dir: Path, task: str, session: str, read: Callable[[Any], T], timeout: float = 30.0) -> T:
    """What `read` takes from the stored demo (an h5py group) of `session` that has its pairing events,
    waiting for the recorder's background commit."""
    import h5py

    found: list[T] = []

    def look() -> bool:
        for path in data_dir.glob(f"{task}-*.hdf5"):
            try:  # the worker keeps the file open between demos: read without its lock, retry if torn
                with h5py.File(path, "r", locking=False) as f:
                    for demo in f["data"].values():
                        if demo.attrs.get("session") == session and "events" in demo.attrs:
                            found.append(read(demo))
                            return True
            except (OSError, KeyError):
                continue
        return False

    wait_for(look, timeout, f"a demo of {session} with events")
    return found[0]


def own_database(redis_server: RedisServer) -> str:
    """The URL of an emptied Redis database that no other test of the session is given."""
    url = f"redis://127.0.0.1:{redis_server.port}/{next(_databases)}"
    redis.Redis.from_url(url).flushdb()
    return url


def make_platform(redis_server: RedisServer, **env_extra: str) -> Platform:
    """A platform on its own Redis database, so workers of other platforms never join its pools."""
    url = own_database(redis_server)
    env = {
        **os.environ,
        "COBALT_REDIS_URL": url,
        "COBALT_DATA_DIR": tempfile.mkdtemp(prefix="cobalt-test-data-"),
        "COBALT_SECRET": SECRET,
        "PYTHONPATH": ROOT,
        "COBALT_DISCONNECT_GRACE_S": "0.5",
        "COBALT_HEARTBEAT_TTL_MS": "1500",
        "COBALT_HEARTBEAT_INTERVAL_S": "0.3",
        # A stopping gateway gives its clients this long to leave before it releases their sessions
        # (10 s in production); a test's clients leave when the test ends, not when told.
        "COBALT_SHUTDOWN_GRACE_S": "1",
        **env_extra,
    }
    return Platform(url, free_port(), env)


@pytest.fixture(scope="module")
def platform16(redis_server: RedisServer) -> Iterator[Platform]:
    """One open-mode gateway and one 16-slot lift worker, shared by a test module."""
    plat = make_platform(redis_server)
    plat.start_worker("w1", 16)
    plat.wait_workers(1)
    plat.start_gateway()
    yield plat
    plat.stop()


class Client:
    """A test client speaking the protocol; `expect` skips unrelated messages (e.g. state)."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.seq = 0
        self.states: list[dict[str, Any]] = []

    @classmethod
    async def connect(cls, url: str) -> Client:
        return cls(await websockets.connect(url, compression=None, max_size=2**22))

    async def send(self, msg: dict[str, Any] | str | bytes) -> None:
        await self.ws.send(msg if isinstance(msg, str | bytes) else json.dumps(msg))

    async def next_of(self, kinds: tuple[str, ...], timeout: float = 10.0) -> dict[str, Any]:
        """The next message of one of these types (states are kept in `states`, others skipped)."""

        async def loop() -> dict[str, Any]:
            while True:
                msg = json.loads(await self.ws.recv())
                if msg["type"] == "state":
                    self.states.append(msg)
                if msg["type"] in kinds:
                    return msg

        return await asyncio.wait_for(loop(), timeout)

    async def expect(self, kind: str, timeout: float = 10.0) -> dict[str, Any]:
        """The next message of this type; an error before it fails the test."""
        msg = await self.next_of((kind, "error"), timeout)
        if msg["type"] != kind:
            raise AssertionError(f"expected {kind}, got error {msg}")
        return msg

    @classmethod
    async def joined(cls, url: str, device: str = "script") -> Client:
        """Connected, said hello and joined lift (assigned or queued)."""
        client = await cls.connect(url)
        await client.hello()
        await client.join(device=device)
        return client

    async def hello(self, token: str | None = None) -> dict[str, Any]:
        await self.send({"type": "hello", "token": token} if token else {"type": "hello"})
        return await self.expect("welcome")

    async def join(self, task: str = "lift", region: str = "local", device: str = "script") -> dict[str, Any]:
        await self.send({"type": "join", "task": task, "region": region, "device": device})
        while True:
            msg = json.loads(await asyncio.wait_for(self.ws.recv(), 10))
            if msg["type"] in ("assigned", "queued", "error"):
                return msg

    async def pose(self, p: list[float], q: list[float] | None = None, engaged: bool = True) -> None:
        self.seq += 1
        await self.send(
            {
                "type": "cmd",
                "seq": self.seq,
                "t": time.time() * 1000,
                "mode": "pose",
                "pose": {"p": p, "q": q or [1, 0, 0, 0]},
                "engaged": engaged,
            }
        )

    async def state_after(self, seq: int, timeout: float = 10.0) -> dict[str, Any]:
        async def loop() -> dict[str, Any]:
            while True:
                msg = await self.expect("state")
                if msg["seq"] >= seq:
                    return msg

        return await asyncio.wait_for(loop(), timeout)

    async def close(self) -> None:
        """The closing handshake, reading (and dropping) what still arrives meanwhile.

        A client that stopped reading has a full receive queue; websockets then pauses reading the
        socket, never sees the gateway's close frame and waits out its close_timeout (10 s)."""

        async def discard() -> None:
            with contextlib.suppress(websockets.ConnectionClosed):
                async for _ in self.ws:
                    pass

        reader = asyncio.create_task(discard())
        try:
            await self.ws.close()
        finally:
            reader.cancel()
            await asyncio.gather(reader, return_exceptions=True)


async def close_all(clients: list[Client]) -> None:
    """Close the clients a test opened, before it stops its platform: one left open keeps the
    gateway's SIGTERM drain waiting for its 10 s grace (the test's loop, blocked in the synchronous
    stop, cannot answer), and the stop then kills it."""
    for c in clients:
        with contextlib.suppress(Exception):
            await c.close()

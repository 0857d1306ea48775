"""Fixtures shared by the suite: a real redis-server per test session (never a mock)."""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Iterator

import pytest
import redis

from protocol.local import free_port, redis_server_argv

# Before any test module imports mujoco: it picks its GL backend at import (workers render headless).
os.environ.setdefault("MUJOCO_GL", "egl")


class RedisServer:
    """A private redis-server on a free loopback port; restartable for fault tests.

    It has DATABASES logical databases: every integration platform of the session gets one of its
    own (tests/integration/conftest.py), so workers of one module never join another's pools."""

    DATABASES = 256

    def __init__(self) -> None:
        if shutil.which("redis-server") is None:
            pytest.fail("redis-server is not installed: apt-get install redis-server (make test does this)")
        self.port = free_port()
        self.dir = tempfile.mkdtemp(prefix="cobalt-redis-")
        self.proc: subprocess.Popen[bytes] | None = None
        self.start()

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> None:
        args = [*redis_server_argv(self.port, self.dir), "--databases", str(self.DATABASES)]
        self.proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                redis.Redis(port=self.port).ping()
                return
            except redis.ConnectionError:
                time.sleep(0.05)
        raise RuntimeError("redis-server did not start")

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.terminate()
            self.proc.wait(10)
            self.proc = None


@pytest.fixture(scope="session")
def redis_server() -> Iterator[RedisServer]:
    server = RedisServer()
    yield server
    server.stop()
    shutil.rmtree(server.dir, ignore_errors=True)


@pytest.fixture
def redis_url(redis_server: RedisServer) -> str:
    redis.Redis.from_url(redis_server.url).flushall()
    return redis_server.url

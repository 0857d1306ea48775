"""Redis with a password (the chart's default): every service connects through protocol.bus,
which takes the password from $COBALT_REDIS_PASSWORD (the chart sets it from a Secret)."""

from __future__ import annotations

import shutil
import subprocess
import tempfile
import time
from collections.abc import Iterator

import pytest
import redis

from protocol.bus import connect, connect_async
from protocol.keys import PoolKeys
from protocol.local import free_port, redis_server_argv
from protocol.registry import AsyncRegistry, Registry

PASSWORD = "s3cret-for-the-test"


@pytest.fixture
def locked_redis() -> Iterator[str]:
    port, tmp = free_port(), tempfile.mkdtemp(prefix="cobalt-redis-auth-")
    proc = subprocess.Popen(
        [*redis_server_argv(port, tmp), "--requirepass", PASSWORD], stdout=subprocess.DEVNULL
    )
    url = f"redis://127.0.0.1:{port}/0"
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            redis.Redis.from_url(url, password=PASSWORD).ping()
            break
        except redis.ConnectionError:
            time.sleep(0.05)
    yield url
    proc.terminate()
    proc.wait(10)
    shutil.rmtree(tmp, ignore_errors=True)


async def test_the_password_comes_from_the_environment(
    locked_redis: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("COBALT_REDIS_PASSWORD", raising=False)
    with pytest.raises(redis.AuthenticationError):
        connect(locked_redis).ping()  # Redis refuses a client without it
    monkeypatch.setenv("COBALT_REDIS_PASSWORD", PASSWORD)
    pool = PoolKeys("lift", "auth")
    assert Registry(connect(locked_redis)).register(pool, "w1", 2, 60_000, {}) == 2
    client = connect_async(locked_redis, max_connections=4)
    try:
        assert (await AsyncRegistry(client).claim(pool, "s")).worker == "w1"
    finally:
        await client.aclose()
    monkeypatch.setenv("COBALT_REDIS_PASSWORD", "wrong")
    assert connect(f"redis://:{PASSWORD}@{locked_redis.split('//')[1]}").ping()  # a URL's own password wins

"""cobalt_gateway_redis_up (the CobaltRedisUnreachable alert) follows a real Redis going away and back."""

from __future__ import annotations

import urllib.request
from collections.abc import Iterator

import pytest
from prometheus_client.parser import text_string_to_metric_families

from tests.conftest import RedisServer
from tests.integration.conftest import make_platform, wait_for


@pytest.fixture
def own_redis() -> Iterator[RedisServer]:
    server = RedisServer()  # private: this test stops it
    yield server
    server.stop()


def redis_up(url: str) -> float | None:
    with urllib.request.urlopen(f"{url}/metrics", timeout=2) as resp:
        for fam in text_string_to_metric_families(resp.read().decode()):
            if fam.name == "cobalt_gateway_redis_up":
                return fam.samples[0].value
    return None


def test_redis_up_drops_to_0_while_redis_is_gone_and_returns(own_redis: RedisServer) -> None:
    plat = make_platform(own_redis)
    try:
        plat.start_gateway()
        assert redis_up(plat.http_url) == 1
        own_redis.stop()
        wait_for(lambda: redis_up(plat.http_url) == 0, 15, "redis_up 0 without Redis")
        own_redis.start()
        wait_for(lambda: redis_up(plat.http_url) == 1, 15, "redis_up 1 again")
    finally:
        plat.stop()

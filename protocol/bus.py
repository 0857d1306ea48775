"""Connecting to the bus: one Redis server (`redis://`), or a Redis Cluster (`redis+cluster://`).

Every service opens its Redis through here, so switching a deployment to a Redis Cluster is one
URL: `redis+cluster://[:password@]host:port` names any node (a seed; the client learns the rest
and follows failovers and slot moves). The key layout needs no change: every key a script touches
carries its pool's `{task:region}` hash tag and is passed in KEYS (protocol/registry.py).
"""

from __future__ import annotations

import os
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import redis
import redis.asyncio as aioredis
from redis.asyncio.cluster import RedisCluster as AsyncRedisCluster
from redis.cluster import RedisCluster

CLUSTER_SCHEMES = {"redis+cluster": "redis", "rediss+cluster": "rediss"}
PASSWORD_ENV = "COBALT_REDIS_PASSWORD"  # the chart sets it from a Secret; never put it in a URL there

SyncClient = redis.Redis | RedisCluster
AsyncClient = aioredis.Redis | AsyncRedisCluster


def is_cluster(url: str) -> bool:
    return urlsplit(url).scheme in CLUSTER_SCHEMES


def _seed(url: str) -> str:
    """The cluster URL as redis-py's RedisCluster.from_url reads it (plain scheme, no database)."""
    parts = urlsplit(url)
    return urlunsplit((CLUSTER_SCHEMES[parts.scheme], parts.netloc, "", parts.query, ""))


def _auth(url: str, options: dict[str, Any]) -> dict[str, Any]:
    """$COBALT_REDIS_PASSWORD, unless the URL or the caller gives a password already."""
    password = os.environ.get(PASSWORD_ENV, "")
    if password and urlsplit(url).password is None and "password" not in options:
        return {**options, "password": password}
    return options


def connect(url: str, **options: Any) -> SyncClient:
    """A sync client for `url`; options go to redis-py (socket_timeout, ...)."""
    options = _auth(url, options)
    if is_cluster(url):
        return RedisCluster.from_url(_seed(url), **options)
    return redis.Redis.from_url(url, **options)


def connect_async(url: str, max_connections: int | None = None, **options: Any) -> AsyncClient:
    """An asyncio client for `url`. `max_connections` bounds the pool (per node on a cluster);
    a single server then waits for a free connection (up to 10 s) instead of failing."""
    options = _auth(url, options)
    if is_cluster(url):
        if max_connections is not None:
            options["max_connections"] = max_connections
        return AsyncRedisCluster.from_url(_seed(url), **options)
    if max_connections is None:
        return aioredis.Redis.from_url(url, **options)
    pool = aioredis.BlockingConnectionPool.from_url(
        url, max_connections=max_connections, timeout=10, **options
    )
    return aioredis.Redis(connection_pool=pool)

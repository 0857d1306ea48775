"""Curriculum scores into operator profiles: the Redis writes behind `protocol.profile`'s pure merge.

A scored (curriculum) attempt counts when its demo is stored (`profile.counts_as_attempt`): at its
commit, told through `episode_end`, or, where the demo store could not take it then (the operator
heard `recording_pending`), when a later sweep stores it (`worker.demo_writer.SweptAttempt`).
Both go through `record_score`, so a profile never depends on which of the two stored the demo.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping

import redis

from protocol import profile
from protocol.keys import user_attempts, user_profile
from worker.demo_writer import SweptAttempt

log = logging.getLogger("cobalt.worker")


def record_score(
    client: redis.Redis, task: str, user: str, device: str, metrics: Mapping[str, float], reason: str
) -> None:
    """Merge one attempt into the user's profile (gating reads it) and append it to their history.
    The merge runs under WATCH/MULTI: two workers finishing at once lose neither attempt. A Redis
    failure is logged; the demo keeps the score, only the profile misses it."""
    device = device or "unknown"
    key, name = user_profile(user), profile.field(task, device)
    now = time.time()
    history = profile.encode_attempt(profile.attempt(task, device, metrics, reason, now))
    try:
        with client.pipeline() as pipe:
            for _ in range(10):
                try:
                    pipe.watch(key)
                    raw = pipe.hget(key, name)
                    entry = profile.record_attempt(profile.decode(raw) if raw else None, metrics, reason, now)
                    pipe.multi()
                    pipe.hset(key, name, profile.encode(entry))
                    pipe.execute()
                    break
                except redis.WatchError:
                    continue
        # Its own command, not in the transaction: the two keys are on different Cluster slots.
        client.rpush(user_attempts(user), history)  # the study's pre/post history
    except redis.RedisError as exc:
        log.warning("could not record %s's %s score in the profile: %s", user, task, exc)


def swept_recorder(client: redis.Redis, task: str) -> Callable[[SweptAttempt], None]:
    """The recorder's `on_swept_attempt` for a scored task: counts what the commit would have."""

    def heard(attempt: SweptAttempt) -> None:
        if attempt.user and profile.counts_as_attempt(attempt.metrics, attempt.reason):
            record_score(client, task, attempt.user, attempt.device, attempt.metrics, attempt.reason)

    return heard

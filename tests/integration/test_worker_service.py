"""The worker shell in-process with collaborators passed in: a real Redis client and a real engine
(no recorder, no video), driven tick by tick through `step_once`."""

from __future__ import annotations

import msgspec
import redis

from protocol.keys import PoolKeys
from protocol.messages import Pose, SessionCommand, State, session_command_encoder
from protocol.registry import Registry
from protocol.settings import Settings
from worker.engine import VectorEnv
from worker.service import WorkerService
from worker.tasks import get_task

POOL = PoolKeys("lift", "inproc")


def test_an_injected_worker_serves_a_session_and_drains(redis_url: str) -> None:
    client = redis.Redis.from_url(redis_url)
    task = get_task("lift")
    env = VectorEnv(task, 2, threads=1)
    service = WorkerService(
        Settings(redis_url=redis_url, drain_grace_s=60), task, POOL, client, env, worker_id="w1"
    )
    try:
        service.register()
        registry = Registry(client)
        assert registry.claim(POOL, "s1").status == "assigned"
        for seq in range(1, 4):
            cmd = SessionCommand(
                seq=seq,
                t_sent=1.0,
                t_recv=2.0,
                mode="pose",
                pose=Pose([0.0, 0.0, 0.0], [1, 0, 0, 0]),
                engaged=True,
            )
            client.set(POOL.cmd("s1"), session_command_encoder.encode(cmd))
            service.step_once()
        states = [msgspec.json.decode(f[b"m"], type=State) for _, f in client.xrange(POOL.state("s1"))]
        # The attach arrives in the first tick's read, with no command read for it yet: seq -1.
        assert [s.seq for s in states] == [-1, 2, 3] and states[-1].step == 3 and states[-1].worker == "w1"

        service.start_drain()
        assert client.sismember(POOL.draining, "w1")
        assert registry.claim(POOL, "s2").status == "queued"  # a draining worker takes no one new
        assert not service.drain.done(0.0, service.core.used)
        registry.release(POOL, "s1")
        service.step_once()  # applies the detach
        assert service.core.used == 0 and service.drain.done(0.0, service.core.used)
    finally:
        service.shutdown()

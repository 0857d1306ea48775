"""`cobalt up` as a user runs it: embedded Redis, gateway, local autoscaling of worker processes."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import urllib.request
from collections.abc import Iterator

import pytest
import redis

from protocol.keys import PoolKeys
from protocol.local import free_port
from protocol.registry import Registry
from tests.integration.conftest import ROOT, Client, wait_for

POOL = PoolKeys("lift", "local")


class CobaltUp:
    def __init__(self, *args: str) -> None:
        self.port = free_port()
        env = {**os.environ, "PYTHONPATH": ROOT, "COBALT_DISCONNECT_GRACE_S": "0.3",
               "COBALT_HEARTBEAT_TTL_MS": "1500", "COBALT_HEARTBEAT_INTERVAL_S": "0.3"}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "cobalt.cli", "up", "--port", str(self.port), *args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=ROOT,
        )
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)

    @property
    def output(self) -> str:
        return "".join(self.lines)

    def redis(self) -> redis.Redis:
        match = re.search(r"Redis at (redis://\S+)", self.output)
        assert match, self.output
        return redis.Redis.from_url(match.group(1))


@pytest.fixture
def cobalt_up(tmp_path: object) -> Iterator[CobaltUp]:
    up = CobaltUp("--slots", "2", "--min-workers", "1", "--max-workers", "2", "--scale-down-delay", "3",
                  "--video", "off", "--data-dir", str(tmp_path))
    try:
        wait_for(lambda: "Cobalt is up" in up.output or up.proc.poll() is not None, 90, "cobalt up")
        assert up.proc.poll() is None, up.output
        yield up
    finally:
        if up.proc.poll() is None:
            up.proc.send_signal(signal.SIGINT)
            up.proc.wait(30)


def test_cobalt_up_prints_the_url_and_serves_the_client_page(cobalt_up: CobaltUp) -> None:
    url = f"http://127.0.0.1:{cobalt_up.port}/"
    assert url in cobalt_up.output and "OPEN MODE" in cobalt_up.output
    with urllib.request.urlopen(url + "healthz") as resp:
        assert json.loads(resp.read())["tasks"] == ["lift"]
    cobalt_up.proc.send_signal(signal.SIGINT)
    assert cobalt_up.proc.wait(30) == 0
    assert "stopped" in cobalt_up.output


async def test_local_autoscaling_adds_a_worker_for_the_queue_and_stops_it_when_idle(
    cobalt_up: CobaltUp,
) -> None:
    reg = Registry(cobalt_up.redis())
    url = f"ws://127.0.0.1:{cobalt_up.port}/ws"
    clients = [await Client.connect(url) for _ in range(3)]
    for c in clients:
        await c.hello()
    first = [await c.join() for c in clients[:2]]
    assert [r["type"] for r in first] == ["assigned", "assigned"]
    third = await clients[2].join()
    assert third["type"] == "queued"
    assigned = await clients[2].expect("assigned", timeout=60)  # a second worker process started
    assert assigned["worker"] != first[0]["worker"]
    assert len(reg.status(POOL).workers) == 2
    await clients[2].send({"type": "leave"})
    await clients[2].close()
    # The idle worker stops after the delay; the busy one keeps both sessions.
    wait_for(lambda: [w.worker for w in reg.status(POOL).workers] == [first[0]["worker"]], 30,
             "idle worker stopped")
    for c in clients[:2]:
        await c.pose([0.0, 0.0, 0.01])
        assert (await c.state_after(c.seq))["seq"] == c.seq
    assert reg.status(POOL).used == 2


"""`cobalt up` as a user runs it: embedded Redis, gateway, local autoscaling of worker processes."""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import unquote

import pytest
import redis

from cobalt.state import FILE_NAME
from protocol.keys import REVOKED_USERS, PoolKeys
from protocol.local import free_port
from protocol.registry import Registry
from tests.integration.conftest import ROOT, Client, wait_for

POOL = PoolKeys("lift", "local")


class CobaltUp:
    def __init__(self, *args: str, state_dir: str | None = None) -> None:
        self.port = free_port()
        # Its own state folder: other test runs on this machine must not find this platform.
        self.state_dir = state_dir or tempfile.mkdtemp(prefix="cobalt-state-")
        env = {**os.environ, "PYTHONPATH": ROOT, "COBALT_DISCONNECT_GRACE_S": "0.3",
               "COBALT_HEARTBEAT_TTL_MS": "1500", "COBALT_HEARTBEAT_INTERVAL_S": "0.3",
               "COBALT_STATE_DIR": self.state_dir}
        for name in ("COBALT_REDIS_URL", "COBALT_SECRET", "COBALT_DATA_DIR"):
            env.pop(name, None)
        self.env = env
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


    def cli(self, *args: str) -> subprocess.CompletedProcess[str]:
        """Another `cobalt` command run beside it, with none of the platform's settings in its env."""
        return subprocess.run([sys.executable, "-m", "cobalt.cli", *args], capture_output=True, text=True,
                              env=self.env, cwd=ROOT, timeout=60)


@contextlib.contextmanager
def running(*args: str) -> Iterator[CobaltUp]:
    up = CobaltUp(*args)
    try:
        wait_for(lambda: "Cobalt is up" in up.output or up.proc.poll() is not None, 90, "cobalt up")
        assert up.proc.poll() is None, up.output
        wait_for(lambda: "Ctrl-C" in up.output, 10, "the start-up banner")
        yield up
    finally:
        if up.proc.poll() is None:
            up.proc.send_signal(signal.SIGINT)
            up.proc.wait(30)


@pytest.fixture
def cobalt_up(tmp_path: object) -> Iterator[CobaltUp]:
    with running("--slots", "2", "--min-workers", "1", "--max-workers", "2", "--scale-down-delay", "3",
                 "--video", "off", "--data-dir", str(tmp_path)) as up:
        yield up


def test_cobalt_up_says_where_demos_go_and_other_commands_find_it(tmp_path: Path) -> None:
    with running("--slots", "1", "--video", "off", "--data-dir", str(tmp_path)) as up:
        demos = re.search(r"demos go to (\S+)", up.output)
        assert demos and Path(demos.group(1)).is_absolute(), up.output
        assert Path(demos.group(1)).parent == tmp_path.resolve()
        exported = re.search(r"export COBALT_REDIS_URL=(redis://\S+)", up.output)
        assert exported, up.output
        # No --redis and no COBALT_REDIS_URL: revoke finds the running platform's Redis itself.
        revoked = up.cli("token", "revoke", "--user", "ada")
        assert revoked.returncode == 0, revoked.stderr
        assert redis.Redis.from_url(exported.group(1)).hexists(REVOKED_USERS, "ada")
        assert (tmp_path / FILE_NAME).exists()
    # Stopped: a clear one-line error, not a traceback from a connection to 127.0.0.1:6379.
    after = up.cli("token", "revoke", "--user", "ada")
    assert after.returncode == 2 and "no running `cobalt up` found" in after.stderr, after.stderr
    assert "Traceback" not in after.stderr and len(after.stderr.strip().splitlines()) == 1
    assert not (tmp_path / FILE_NAME).exists()


def test_cobalt_up_help_shows_the_defaults() -> None:
    out = subprocess.run([sys.executable, "-m", "cobalt.cli", "up", "--help"], capture_output=True,
                         text=True, cwd=ROOT, timeout=60).stdout
    out = " ".join(out.split())  # argparse wraps to the terminal's width
    for default in ("(default: 8765)", "(default: 127.0.0.1)", "(default: 16)", "(default: lift)",
                    "./cobalt-data"):
        assert default in out, out


async def test_secure_up_and_token_create_print_join_links_that_work(tmp_path: Path) -> None:
    with running("--secure", "--slots", "1", "--video", "off", "--data-dir", str(tmp_path)) as up:
        base = f"http://127.0.0.1:{up.port}/"
        link = re.search(r"(http://\S+/#token=(\S+))", up.output)
        assert link and link.group(1).startswith(base), up.output
        made = up.cli("token", "create", "--user", "bea", "--tasks", "lift", "--url", base)
        assert made.returncode == 0, made.stderr  # the running platform's key: no COBALT_SECRET needed
        own = re.search(r"join link: (\S+#token=(\S+))", made.stdout)
        assert own, made.stdout
        for token, user in ((unquote(link.group(2)), "demo"), (unquote(own.group(2)), "bea")):
            c = await Client.connect(f"ws://127.0.0.1:{up.port}/ws")
            assert (await c.hello(token))["user"] == user
            await c.close()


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
    try:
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
    finally:  # idle clients left open hold the gateway's shutdown (it waits for them to leave)
        for c in clients:
            with contextlib.suppress(Exception):
                await c.close()

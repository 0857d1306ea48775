"""The services under the pods' security context: a read-only root filesystem with only the pod's
emptyDirs writable, no capabilities, no privilege escalation (tests/integration/readonly.py; the chart
test checks the same mounts and settings are what the chart and the operator render).

A real gateway and a real worker (video on, recording on, storage on a file:// store) each run in
their own read-only mount namespace; a session drives one episode. What must hold: the worker
registers, publishes video frames, and the episode reaches the store (its journal written and then
removed in the journal emptyDir); the gateway serves the session. A service that wrote anywhere else
fails here, as it would in the pod.
"""

from __future__ import annotations

import subprocess
import sys
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
import redis

from protocol.keys import PoolKeys
from protocol.local import free_port, gateway_argv, worker_argv
from tests.conftest import RedisServer
from tests.integration import readonly
from tests.integration.conftest import ROOT, Client, Platform, make_platform, wait_for
from tests.integration.test_recording import scripted_episode

POOL = PoolKeys("lift", "local")


@pytest.fixture
def sandboxed(redis_server: RedisServer, tmp_path: Path) -> Iterator[tuple[Platform, dict[str, Path]]]:
    why = readonly.available()
    if why:
        pytest.skip(why)
    dirs = {name: tmp_path / name for name in ("journal", "store", "worker-tmp", "gateway-tmp")}
    for d in dirs.values():
        d.mkdir()
    plat = make_platform(redis_server, COBALT_DATA_DIR=str(dirs["journal"]), COBALT_RUN="ro")
    yield plat, dirs
    plat.stop()


def _ok(url: str) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=2) as resp:
            return resp.status == 200
    except OSError:
        return False


def test_the_sandbox_is_read_only_but_for_the_given_directories(tmp_path: Path) -> None:
    """The stand-in itself: a write outside the writable directories fails, one inside succeeds."""
    why = readonly.available()
    if why:
        pytest.skip(why)
    ok, outside = tmp_path / "ok", tmp_path.parent / f"{tmp_path.name}-outside"
    ok.mkdir()
    code = "import sys; open(sys.argv[1], 'w').write('x')"
    inside = subprocess.run(
        readonly.wrap([sys.executable, "-c", code, str(ok / "f")], [str(ok)]), capture_output=True, text=True
    )
    assert inside.returncode == 0, inside.stderr
    denied = subprocess.run(
        readonly.wrap([sys.executable, "-c", code, str(outside)], [str(ok)]), capture_output=True, text=True
    )
    assert denied.returncode != 0 and "Read-only file system" in denied.stderr
    assert not outside.exists()
    caps = subprocess.run(
        readonly.wrap(["grep", "CapEff", "/proc/self/status"], []), capture_output=True, text=True
    )
    assert caps.stdout.split()[-1] == "0000000000000000"  # no capability at all


async def test_gateway_and_worker_serve_and_record_on_a_read_only_root(
    sandboxed: tuple[Platform, dict[str, Path]],
) -> None:
    plat, dirs = sandboxed
    metrics = free_port()
    worker_env = {
        **plat.env,
        "COBALT_STORAGE_URL": f"file://{dirs['store']}",
        "TMPDIR": str(dirs["worker-tmp"]),
        "HOME": str(dirs["worker-tmp"]),
        "XDG_CACHE_HOME": str(dirs["worker-tmp"] / ".cache"),
    }
    argv = worker_argv("lift", "local", 1, threads=1, video="128", metrics_port=metrics)
    writable = [str(dirs["journal"]), str(dirs["worker-tmp"])]
    worker = plat.processes.spawn(
        "worker ro", readonly.wrap(argv, [*writable, str(dirs["store"])]), worker_env, cwd=ROOT
    )
    gateway_env = {**plat.env, "TMPDIR": str(dirs["gateway-tmp"]), "HOME": str(dirs["gateway-tmp"])}
    gw_argv = readonly.wrap(gateway_argv("127.0.0.1", plat.port, True), [str(dirs["gateway-tmp"])])
    plat.processes.spawn("gateway ro", gw_argv, gateway_env, cwd=ROOT)
    wait_for(lambda: _ok(f"http://127.0.0.1:{metrics}/readyz"), 60, "the read-only worker ready")
    wait_for(lambda: _ok(plat.http_url + "/healthz"), 30, "the read-only gateway healthy")

    c = await Client.connect(plat.ws_url)
    await c.hello()
    assigned = await c.join()
    assert assigned["type"] == "assigned", assigned
    end = await scripted_episode(c, [0.05, 0.0, -0.04], 30, {"type": "end", "success": True})
    assert end["kept"], end
    client = redis.Redis.from_url(plat.redis_url)
    assert (
        client.xlen(POOL.frames(assigned["session"])) > 0
    )  # rendered and encoded (x264) on a read-only root
    await c.send({"type": "leave"})
    await c.close()

    stored = lambda: list((dirs["store"] / "episodes" / "lift").glob("*.hdf5"))  # noqa: E731
    wait_for(lambda: len(stored()) == 1, 60, "the episode in the store")
    wait_for(lambda: not list((dirs["journal"] / "journal").glob("*.journal*")), 30, "its journal removed")
    assert worker.poll() is None

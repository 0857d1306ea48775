"""Video from outside the cluster: a browser gets the media only through TURN, and none without it.

Three network namespaces stand in for the Internet, a cluster edge and a cluster:
- `pub`: the browser (headless Chromium, driven by tests/browser/turn_page.py), 10.X.1.10;
- `edge`: dual-homed (10.X.1.2 towards `pub`, 10.X.2.2 towards `clu`), forwarding nothing (as a
  node's load balancer only exposes chosen ports): it runs Debian's turnserver with the arguments the
  chart renders for its coturn (turn.enabled), on 10.X.1.2, the "public" TURN address, and a TCP
  forwarder for the gateway's port (the Ingress: the page and the WebSocket get through, UDP does not);
- `clu`: Redis, a worker with video, and the gateway, 10.X.2.10; its route to 10.X.1.0/24 reaches only
  the edge's own addresses (the edge does not forward), as a pod reaches a LoadBalancer IP.
So no UDP path joins browser and gateway except the relay. With the gateway's TURN settings (what the
chart sets: COBALT_TURN_URLS and the shared secret), the browser decodes video over a relay candidate;
without them, the same setup decodes nothing.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from protocol.local import Processes, gateway_argv, worker_argv
from tests.chart.conftest import helm  # noqa: F401 - the real helm binary fixture
from tests.chart.test_chart import by_kind, render

ROOT = Path(__file__).resolve().parents[2]
SECRET = "turn-test-shared-secret"
TAG = f"{os.getpid() % 10000}"
SUBNET = f"10.{150 + os.getpid() % 50}"  # per run: two runs on one machine never share addresses
NS = {name: f"cobturn{TAG}-{name}" for name in ("pub", "edge", "clu")}
PUB, EDGE_PUB, EDGE_CLU, CLU = f"{SUBNET}.1.10", f"{SUBNET}.1.2", f"{SUBNET}.2.2", f"{SUBNET}.2.10"
PORT = 8765


def _sh(*args: str) -> None:
    subprocess.run(args, check=True, capture_output=True, text=True)


def _in(ns: str, *argv: str) -> list[str]:
    return ["ip", "netns", "exec", NS[ns], *argv]


@pytest.fixture(scope="module")
def network() -> Iterator[None]:
    from tests.integration import netns

    why = netns.available()
    if why:
        pytest.skip(why)
    for tool in ("turnserver", "redis-server"):
        if shutil.which(tool) is None:
            pytest.fail(f"{tool} is not installed (scripts/install-system-deps.sh installs it)")
    if not os.path.exists("/usr/bin/chromium"):
        pytest.skip("/usr/bin/chromium is missing (apt-get install chromium)")
    pytest.importorskip("playwright")
    try:
        for ns in NS.values():
            _sh("ip", "netns", "add", ns)
            _sh("ip", "-n", ns, "link", "set", "lo", "up")
        for a, b, a_ip, b_ip in (("pub", "edge", PUB, EDGE_PUB), ("clu", "edge", CLU, EDGE_CLU)):
            _sh(
                "ip",
                "link",
                "add",
                f"ct{TAG}{a}",
                "netns",
                NS[a],
                "type",
                "veth",
                "peer",
                "name",
                f"ct{TAG}{a}e",
                "netns",
                NS[b],
            )
            for ns, dev, ip in ((a, f"ct{TAG}{a}", a_ip), (b, f"ct{TAG}{a}e", b_ip)):
                _sh("ip", "-n", NS[ns], "addr", "add", f"{ip}/24", "dev", dev)
                _sh("ip", "-n", NS[ns], "link", "set", dev, "up")
        _sh(*_in("edge", "sysctl", "-qw", "net.ipv4.ip_forward=0"))
        _sh("ip", "-n", NS["clu"], "route", "add", f"{SUBNET}.1.0/24", "via", EDGE_CLU)
        yield
    finally:
        for ns in NS.values():
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, check=False)


def _coturn_argv(helm_bin: str, tmp: Path) -> list[str]:
    """The chart's coturn arguments (turn.enabled), with the secret and this topology's addresses."""
    docs = render(helm_bin, "--set", "turn.enabled=true", "--set", f"turn.host={EDGE_PUB}")
    (dep,) = [d for d in by_kind(docs, "Deployment") if d["metadata"]["name"] == "r-cobalt-turn"]
    (c,) = dep["spec"]["template"]["spec"]["containers"]
    args = [a.replace("$(TURN_SECRET)", SECRET) for a in c["args"] if not a.startswith(("--pidfile", "--db"))]
    # In the pod it listens on its one address; here the edge has two: the public one only.
    return [
        "turnserver",
        *args,
        f"--pidfile={tmp / 'turnserver.pid'}",
        f"--listening-ip={EDGE_PUB}",
        f"--relay-ip={EDGE_PUB}",
    ]


def _gateway_env(helm_bin: str) -> dict[str, str]:
    """The TURN part of the gateway's environment, as the chart renders it (the secret filled in)."""
    docs = render(helm_bin, "--set", "turn.enabled=true", "--set", f"turn.host={EDGE_PUB}")
    (gw,) = [d for d in by_kind(docs, "Deployment") if d["metadata"]["name"] == "r-cobalt-gateway"]
    env = {e["name"]: e.get("value", "") for e in gw["spec"]["template"]["spec"]["containers"][0]["env"]}
    return {
        "COBALT_TURN_URLS": env["COBALT_TURN_URLS"],
        "COBALT_TURN_SECRET": SECRET,
        "COBALT_TURN_TTL_S": env["COBALT_TURN_TTL_S"],
        "COBALT_ICE_SERVERS": env["COBALT_ICE_SERVERS"],
    }


def _platform(tmp: Path, turn_env: dict[str, str] | None, helm_bin: str) -> Processes:
    procs = Processes()
    env = {
        **os.environ,
        "PYTHONPATH": str(ROOT),
        "COBALT_REDIS_URL": "redis://127.0.0.1:6379/0",
        "COBALT_RECORD": "0",
        "COBALT_DATA_DIR": str(tmp),
        "COBALT_HEARTBEAT_TTL_MS": "1500",
        "COBALT_HEARTBEAT_INTERVAL_S": "0.3",
        "COBALT_LOG_LIBRARIES": "0",
    }
    procs.spawn(
        "redis",
        _in(
            "clu",
            "redis-server",
            "--port",
            "6379",
            "--bind",
            "127.0.0.1",
            "--save",
            "",
            "--appendonly",
            "no",
            "--dir",
            str(tmp),
        ),
        env,
        log=tmp / "redis.log",
    )
    time.sleep(0.5)
    procs.spawn(
        "worker",
        _in("clu", *worker_argv("lift", "local", 1, threads=1, video="128")),
        {**env, "COBALT_VIDEO": "128"},
        log=tmp / "worker.log",
        cwd=str(ROOT),
    )
    procs.spawn(
        "gateway",
        _in("clu", *gateway_argv("0.0.0.0", PORT, True)),
        {**env, **(turn_env or {})},
        log=tmp / "gateway.log",
        cwd=str(ROOT),
    )
    procs.spawn(
        "ingress",
        _in(
            "edge",
            sys.executable,
            str(ROOT / "tests/browser/tcp_forward.py"),
            EDGE_PUB,
            str(PORT),
            CLU,
            str(PORT),
        ),
        env,
        log=tmp / "ingress.log",
    )
    procs.spawn("turn", _in("edge", *_coturn_argv(helm_bin, tmp)), env, log=tmp / "turn.log")
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # through the ingress, from the browser's side
        probe = subprocess.run(
            _in(
                "pub",
                sys.executable,
                "-c",
                f"import urllib.request as u; print(u.urlopen('http://{EDGE_PUB}:{PORT}/tasks.json',"
                f" timeout=2).read().decode())",
            ),
            capture_output=True,
            text=True,
        )
        if probe.returncode == 0 and "lift" in probe.stdout:
            return procs
        time.sleep(0.5)
    logs = "\n".join(f"--- {p.name}\n{p.read_text()[-2000:]}" for p in tmp.glob("*.log"))
    procs.stop(5)
    raise AssertionError(f"the platform never served the task catalog through the ingress\n{logs}")


def _browse(tmp: Path, seconds: float) -> dict[str, Any]:
    res = subprocess.run(
        _in(
            "pub",
            sys.executable,
            str(ROOT / "tests/browser/turn_page.py"),
            f"http://{EDGE_PUB}:{PORT}",
            str(seconds),
        ),
        capture_output=True,
        text=True,
        timeout=seconds + 90,
        cwd=str(ROOT),
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_the_browser_gets_video_only_through_turn(network: None, helm: str, tmp_path: Path) -> None:  # noqa: F811
    with_turn, without = tmp_path / "turn", tmp_path / "none"
    with_turn.mkdir()
    without.mkdir()
    procs = _platform(with_turn, _gateway_env(helm), helm)
    try:
        got = _browse(with_turn, 30)
    finally:
        procs.stop(10)
    assert got["frames"] >= 10, (got, (with_turn / "gateway.log").read_text()[-3000:])
    assert got["local"] == "relay" or got["remote"] == "relay", got  # the selected pair is relayed
    (server,) = got["ice_servers"]
    assert server["username"].endswith(":browser") and server["credential"]  # minted for this browser

    procs = _platform(without, None, helm)
    try:
        got = _browse(without, 20)
    finally:
        procs.stop(10)
    assert got["ice_servers"] == []
    assert got["frames"] == 0 and got["ice"] not in ("connected", "completed"), got

"""Test hosts on one machine: network namespaces joined by veth links to a bridge (needs root).

Each host gets an address of a per-run 10.x.y.0/24 on its own `eth0`; the test process (root
namespace) joins the bridge too, so it can reach the hosts. Traffic stays between these namespaces:
nothing routes outside. A link is cut on the bridge side, so the host's process keeps running but
loses the network.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass, field


def available() -> str | None:
    """None if namespaces can be made here, else why not."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "iproute2 (ip) is not installed"
    probe = subprocess.run(
        ["ip", "netns", "add", f"cobalt-probe-{os.getpid()}"], capture_output=True, text=True
    )
    if probe.returncode != 0:
        return f"ip netns add failed: {probe.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", f"cobalt-probe-{os.getpid()}"], check=False)
    return None


def sh(*args: str) -> None:
    subprocess.run(args, check=True, capture_output=True, text=True)


@dataclass
class Network:
    hosts: Sequence[str]
    tag: str = field(default_factory=lambda: f"{os.getpid() % 10000}")
    # Per run, like the tag: two runs at once (other checkouts on this machine) with one subnet would
    # each route the other's addresses from the root namespace, and their clients reach the wrong gateway.
    subnet: str = field(default_factory=lambda: f"10.{200 + os.getpid() % 50}.{os.getpid() // 50 % 250}")
    addresses: dict[str, str] = field(default_factory=dict)

    def ns(self, host: str) -> str:
        return f"cob{self.tag}-{host}"

    @property
    def hub(self) -> str:
        return f"cob{self.tag}-hub"

    def _peer(self, host: str) -> str:
        return f"c{self.tag}{host[:6]}"  # the bridge-side end; interface names are at most 15 chars

    def up(self) -> None:
        sh("ip", "netns", "add", self.hub)
        sh("ip", "-n", self.hub, "link", "add", "br0", "type", "bridge")
        sh("ip", "-n", self.hub, "link", "set", "br0", "up")
        for i, host in enumerate(self.hosts, start=10):
            ns, peer = self.ns(host), self._peer(host)
            sh("ip", "netns", "add", ns)
            sh(
                "ip",
                "link",
                "add",
                "eth0",
                "netns",
                ns,
                "type",
                "veth",
                "peer",
                "name",
                peer,
                "netns",
                self.hub,
            )
            sh("ip", "-n", self.hub, "link", "set", peer, "master", "br0", "up")
            addr = f"{self.subnet}.{i}"
            sh("ip", "-n", ns, "addr", "add", f"{addr}/24", "dev", "eth0")
            sh("ip", "-n", ns, "link", "set", "eth0", "up")
            sh("ip", "-n", ns, "link", "set", "lo", "up")
            self.addresses[host] = addr
        root_end = f"c{self.tag}root"
        sh(
            "ip",
            "link",
            "add",
            root_end,
            "type",
            "veth",
            "peer",
            "name",
            f"c{self.tag}rootp",
            "netns",
            self.hub,
        )
        sh("ip", "-n", self.hub, "link", "set", f"c{self.tag}rootp", "master", "br0", "up")
        sh("ip", "addr", "add", f"{self.subnet}.1/24", "dev", root_end)
        sh("ip", "link", "set", root_end, "up")

    def run(self, host: str, argv: list[str], env: dict[str, str], cwd: str) -> subprocess.Popen[bytes]:
        return subprocess.Popen(["ip", "netns", "exec", self.ns(host), *argv], env=env, cwd=cwd)

    def cut(self, host: str) -> None:
        sh("ip", "-n", self.hub, "link", "set", self._peer(host), "down")

    def restore(self, host: str) -> None:
        sh("ip", "-n", self.hub, "link", "set", self._peer(host), "up")

    def down(self) -> None:
        subprocess.run(["ip", "link", "del", f"c{self.tag}root"], capture_output=True, check=False)
        for host in self.hosts:
            subprocess.run(["ip", "netns", "del", self.ns(host)], capture_output=True, check=False)
        subprocess.run(["ip", "netns", "del", self.hub], capture_output=True, check=False)

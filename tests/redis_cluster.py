"""A real Redis Cluster on loopback for tests: N masters with one replica each (Debian's
redis-server in cluster mode, joined by `redis-cli --cluster create`). Never a mock."""

from __future__ import annotations

import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field

import redis

from protocol.local import free_port, redis_server_argv


@dataclass
class Node:
    port: int
    proc: subprocess.Popen[bytes]

    def client(self) -> redis.Redis:
        return redis.Redis(port=self.port, socket_timeout=5)

    def info(self, section: str) -> dict[str, object]:
        return dict(self.client().info(section))


@dataclass
class RedisCluster:
    masters: int = 3
    nodes: list[Node] = field(default_factory=list)

    def __post_init__(self) -> None:
        if shutil.which("redis-server") is None or shutil.which("redis-cli") is None:
            raise RuntimeError("redis-server/redis-cli missing: apt-get install redis-server")
        self.dir = tempfile.mkdtemp(prefix="cobalt-rcluster-")
        for i in range(self.masters * 2):
            port, bus = free_port(), free_port()  # cluster-port: port+10000 may not be a valid port
            argv = [
                *redis_server_argv(port, self.dir),
                "--cluster-enabled",
                "yes",
                "--cluster-config-file",
                f"nodes-{i}-{port}.conf",
                "--cluster-port",
                str(bus),
                "--cluster-node-timeout",
                "1000",
            ]
            self.nodes.append(Node(port, subprocess.Popen(argv, stdout=subprocess.DEVNULL)))
        self._wait(lambda: all(_pings(n) for n in self.nodes), "nodes up")
        subprocess.run(
            [
                "redis-cli",
                "--cluster",
                "create",
                *(f"127.0.0.1:{n.port}" for n in self.nodes),
                "--cluster-replicas",
                "1",
                "--cluster-yes",
            ],
            check=True,
            capture_output=True,
            timeout=60,
        )
        self._wait(self.healthy, "cluster_state:ok with every replica in sync")

    @property
    def url(self) -> str:
        return f"redis+cluster://127.0.0.1:{self.nodes[0].port}"

    def healthy(self) -> bool:
        try:
            if any(n.client().cluster("info").get("cluster_state") != "ok" for n in self.nodes):
                return False
            roles = [n.info("replication") for n in self.nodes]
        except redis.RedisError:
            return False
        return sum(r["role"] == "master" for r in roles) == self.masters and all(
            r.get("master_link_status") == "up" for r in roles if r["role"] == "slave"
        )

    def master_of(self, key: str, via: Node | None = None) -> Node:
        """The master serving `key`'s slot, as `via` (default: the first node) sees it."""
        client = (via or self.nodes[0]).client()
        slot = client.cluster("keyslot", key)
        for lo, hi, master, *_ in client.execute_command("CLUSTER", "SLOTS"):
            if lo <= slot <= hi:
                return next(n for n in self.nodes if n.port == int(master[1]))
        raise LookupError(key)

    def replica_of(self, master: Node) -> Node:
        for n in self.nodes:
            info = n.info("replication")
            if info["role"] == "slave" and int(str(info["master_port"])) == master.port:
                return n
        raise LookupError(master.port)

    def failover(self, key: str) -> tuple[Node, Node]:
        """Promote the replica of the master serving `key` (CLUSTER FAILOVER: the replica catches up
        first, then takes over; clients are redirected). Waits until every node agrees; returns
        (old master, new master)."""
        master = self.master_of(key)
        replica = self.replica_of(master)
        replica.client().execute_command("CLUSTER", "FAILOVER")

        def done() -> bool:
            return self.healthy() and all(self.master_of(key, via=n).port == replica.port for n in self.nodes)

        self._wait(done, "failover")
        return master, replica

    def kill_master(self, key: str) -> tuple[Node, Node]:
        """SIGKILL the master serving `key` (a crash: no handover, writes not yet replicated are lost)
        and wait until the surviving nodes have promoted its replica (after cluster-node-timeout) and
        agree on it; returns (dead master, new master). The dead node stays down."""
        master = self.master_of(key)
        replica = self.replica_of(master)
        master.proc.kill()
        master.proc.wait(10)
        alive = [n for n in self.nodes if n is not master]

        def promoted() -> bool:
            try:
                if any(n.client().cluster("info").get("cluster_state") != "ok" for n in alive):
                    return False
                return replica.info("replication")["role"] == "master" and all(
                    self.master_of(key, via=n).port == replica.port for n in alive
                )
            except (redis.RedisError, StopIteration):
                return False

        self._wait(promoted, "the crashed master's replica promoted")
        return master, replica

    def _wait(self, check: object, what: str, timeout: float = 30) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if check():  # type: ignore[operator]
                return
            time.sleep(0.1)
        raise RuntimeError(f"redis cluster: timed out waiting for {what}")

    def stop(self) -> None:
        for n in self.nodes:
            if n.proc.poll() is None:
                n.proc.terminate()
        for n in self.nodes:
            n.proc.wait(10)
        shutil.rmtree(self.dir, ignore_errors=True)


def _pings(node: Node) -> bool:
    try:
        return bool(node.client().ping())
    except redis.ConnectionError:
        return False

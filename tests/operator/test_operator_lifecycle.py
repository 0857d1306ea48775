"""The operator's lifecycle against the emulated API server (its own emulator and operator, so
the module starts from a clean API server): duplicate pools, two releases, running workers, a
Redis outage, and the uninstall hook. Helpers are test_operator's."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import redis
from harness import Operator, eventually
from k8semu import Cluster
from test_operator import CRS, DEP, NS, POOLS, ROOT, add_worker, conditions, make_pool, replicas

from protocol.keys import PoolKeys
from protocol.registry import Registry
from tests.conftest import RedisServer


def test_a_second_pool_for_the_same_task_and_region_gets_a_conflict_and_is_not_scaled(
    cluster: Cluster, operator: Operator, redis_url: str
) -> None:
    r = redis.Redis.from_url(redis_url)
    reg, keys = Registry(r), PoolKeys("dup", "eu")
    make_pool(cluster, "dup-a", "dup", "eu")
    eventually(lambda: replicas(cluster, "dup-a") == 1)
    time.sleep(1.1)  # creationTimestamp has a one-second resolution
    make_pool(cluster, "dup-b", "dup", "eu")
    add_worker(cluster, reg, keys, "dup-a", "w0")
    for i in range(6):
        reg.claim(keys, f"s{i}")
    eventually(lambda: replicas(cluster, "dup-a") == 3)  # the first pool serves the whole demand
    cr = eventually(lambda: (c := cluster.get(CRS, NS, "dup-b")) and conditions(c).get("Conflict") and c)
    assert conditions(cr)["Conflict"]["status"] == "True" and "dup-a" in conditions(cr)["Conflict"]["message"]
    assert cluster.get(DEP, NS, "dup-b-workers") is None  # never scaled: no 3 + 3 workers for 3
    assert any(e.get("reason") == "Conflict" and e.get("type") == "Warning"
               for e in cluster.items("v1/events", NS)
               if e.get("involvedObject", {}).get("name") == "dup-b")
    cluster.api("DELETE", f"{POOLS}/dup-b")
    cluster.api("DELETE", f"{POOLS}/dup-a")


def test_a_pool_of_another_release_is_left_to_its_own_operator(cluster: Cluster, operator: Operator) -> None:
    """Two releases in one namespace: this operator (COBALT_RELEASE=r) never touches release s's pools."""
    make_pool(cluster, "other-a", "other", "eu", release="s")
    make_pool(cluster, "mine-a", "mine", "eu")
    eventually(lambda: replicas(cluster, "mine-a") == 1)
    time.sleep(1.0)
    assert cluster.get(DEP, NS, "other-a-workers") is None
    assert not (cluster.get(CRS, NS, "other-a") or {}).get("status")
    cluster.api("DELETE", f"{POOLS}/other-a")
    cluster.api("DELETE", f"{POOLS}/mine-a")


def test_status_reports_running_pods_besides_spec_replicas(cluster: Cluster, operator: Operator) -> None:
    """Pending GPU pods show: `workers` is what the Deployment asks for, `runningWorkers` its Ready
    pods. Setting the Deployment's status stands in for the Deployment controller."""
    make_pool(cluster, "run-a", "run", "eu", minWorkers=3)
    eventually(lambda: replicas(cluster, "run-a") == 3)
    cluster.api("PATCH", f"/apis/apps/v1/namespaces/{NS}/deployments/run-a-workers",
                {"status": {"replicas": 3, "readyReplicas": 1}})
    cr = eventually(lambda: (c := cluster.get(CRS, NS, "run-a"))
                    and c.get("status", {}).get("runningWorkers") == 1 and c)
    assert cr["status"]["workers"] == 3
    cluster.api("DELETE", f"{POOLS}/run-a")


def test_a_redis_outage_is_reported_and_scaling_resumes_within_two_intervals(
    cluster: Cluster, operator: Operator, redis_server: RedisServer
) -> None:
    """Issue 17: a 1.5 s outage froze scaling for ~59 s (kopf's default backoff), silently. Now the
    pool says RedisReachable=False with a Warning event, and scales again within two intervals."""
    make_pool(cluster, "blip-a", "blip", "eu", minWorkers=1)
    eventually(lambda: replicas(cluster, "blip-a") == 1)
    redis_server.stop()
    try:
        cr = eventually(lambda: (c := cluster.get(CRS, NS, "blip-a"))
                        and conditions(c).get("RedisReachable", {}).get("status") == "False" and c)
        assert conditions(cr)["RedisReachable"]["reason"] == "RedisError"
        eventually(lambda: any(e.get("reason") == "RedisUnreachable" and e.get("type") == "Warning"
                               for e in cluster.items("v1/events", NS)
                               if e.get("involvedObject", {}).get("name") == "blip-a"))
    finally:
        redis_server.start()
    reg, keys = Registry(redis.Redis.from_url(redis_server.url)), PoolKeys("blip", "eu")
    add_worker(cluster, reg, keys, "blip-a", "w0")
    for i in range(6):
        reg.claim(keys, f"s{i}")
    eventually(lambda: replicas(cluster, "blip-a") == 3)  # within eventually's 10 s, not after a 60 s backoff
    eventually(lambda: (c := cluster.get(CRS, NS, "blip-a"))
               and conditions(c).get("RedisReachable", {}).get("status") == "True")
    cluster.api("DELETE", f"{POOLS}/blip-a")


def test_the_uninstall_hook_deletes_every_pool_of_the_release_and_their_workers(
    cluster: Cluster, operator: Operator, tmp_path: Path
) -> None:
    """The chart's pre-delete hook runs `python -m cobalt_operator.uninstall` before helm deletes
    the Role: pools are deleted while the operator can still release its finalizer, so nothing is
    left Terminating and no worker Deployment keeps running. Another release's pool stays.
    Runs near the end of the module: it deletes every pool of release r the tests above left."""
    make_pool(cluster, "un-a", "un", "eu")
    make_pool(cluster, "un-b", "un", "us")
    make_pool(cluster, "keep-a", "keep", "eu", release="s")
    eventually(lambda: replicas(cluster, "un-a") == 1 and replicas(cluster, "un-b") == 1)
    cfg = cluster.kubeconfig(tmp_path / "kubeconfig")
    env = {**os.environ, "KUBECONFIG": str(cfg), "PYTHONPATH": str(ROOT)}
    env.pop("KUBERNETES_SERVICE_HOST", None)
    argv = [sys.executable, "-m", "cobalt_operator.uninstall", "--namespace", NS, "--release", "r",
            "--timeout", "240"]
    out = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    releases = [(p["metadata"].get("labels") or {}).get("app.kubernetes.io/instance")
                for p in cluster.items(CRS, NS)]
    assert "deleted" in out.stdout and "r" not in releases
    for name in ("un-a", "un-b"):
        assert cluster.get(CRS, NS, name) is None and cluster.get(DEP, NS, f"{name}-workers") is None
    assert cluster.get(CRS, NS, "keep-a") is not None
    cluster.api("DELETE", f"{POOLS}/keep-a")


@pytest.fixture(autouse=True)
def _operator_alive(operator: Operator) -> None:
    assert operator.error is None, f"kopf died: {operator.error!r}"

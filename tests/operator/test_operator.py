"""The real kopf operator against the emulated API server, with demand from a real Redis.

Workers are fake registry entries (real Registry operations) and their Pods are created by the
test, since the emulator runs no controllers. Timer interval: 0.4 s (conftest).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import redis
from harness import Operator, eventually
from k8semu import Cluster

from cobalt_operator import rbac
from cobalt_operator.resources import (
    BUSY_LABEL,
    DELETION_COST,
    DO_NOT_DISRUPT,
    POOL_LABEL,
    REGION_LABEL,
    RETIRED_LABEL,
    SAFE_TO_EVICT,
    TASK_LABEL,
)
from protocol.keys import POOLS as POOL_SET
from protocol.keys import PoolKeys
from protocol.registry import AsyncRegistry, Registry

ROOT = Path(__file__).resolve().parents[2]
NS = "default"
POOLS = f"/apis/cobalt.dev/v1alpha1/namespaces/{NS}/teleoppools"
DEP = "apps/v1/deployments"
CRS = "cobalt.dev/v1alpha1/teleoppools"
TTL_MS = 600_000  # fake workers never heartbeat; keep them alive for the whole test


def make_pool(
    cluster: Cluster, name: str, task: str, region: str, release: str = "r", **spec: Any
) -> dict[str, Any]:
    body = {"apiVersion": "cobalt.dev/v1alpha1", "kind": "TeleopPool",
            "metadata": {"name": name, "labels": {"app.kubernetes.io/instance": release}},
            "spec": {"task": task, "region": region, "slotsPerWorker": 2, "minWorkers": 1, "maxWorkers": 5,
                     "bufferSlots": 0, "scaleDownDelaySeconds": 60,
                     "template": {"image": "worker:test", "resources": {"limits": {"nvidia.com/gpu": 1}}},
                     **spec}}
    return cluster.api("POST", POOLS, body)


def replicas(cluster: Cluster, pool: str) -> int | None:
    dep = cluster.get(DEP, NS, f"{pool}-workers")
    return None if dep is None else dep["spec"]["replicas"]


def add_worker(
    cluster: Cluster, reg: Registry, keys: PoolKeys, pool: str, worker: str, slots: int = 2
) -> str:
    pod = f"{pool}-{worker}"
    cluster.api("POST", f"/api/v1/namespaces/{NS}/pods", {
        "apiVersion": "v1", "kind": "Pod",
        "metadata": {"name": pod,  # the labels a worker pod has from its template (resources.worker_labels)
                     "labels": {POOL_LABEL: pool, TASK_LABEL: keys.task, REGION_LABEL: keys.region}},
        "spec": {"containers": [{"name": "worker", "image": "worker:test"}]}})
    reg.register(keys, worker, slots, TTL_MS, {"pod": pod, "pid": 0})
    return pod


def conditions(cr: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {c["type"]: c for c in (cr.get("status") or {}).get("conditions") or []}


def cost(cluster: Cluster, pod: str) -> int | None:
    obj = cluster.get("v1/pods", NS, pod)
    value = ((obj or {}).get("metadata", {}).get("annotations") or {}).get(DELETION_COST)
    return None if value is None else int(value)


def test_create_makes_owned_deployment_at_min_workers(
    cluster: Cluster, operator: Operator, redis_url: str
) -> None:
    pool = make_pool(cluster, "lift-a", "lift", "eu", minWorkers=2)
    eventually(lambda: replicas(cluster, "lift-a") == 2)
    # Gateways learn the pool exists (a region to offer, joins to queue) before any worker registers.
    eventually(lambda: redis.Redis.from_url(redis_url).sismember(POOL_SET, "lift:eu"))
    dep = cluster.get(DEP, NS, "lift-a-workers")
    assert dep is not None
    owner = dep["metadata"]["ownerReferences"][0]
    assert (owner["kind"], owner["name"], owner["uid"], owner["controller"]) == (
        "TeleopPool", "lift-a", pool["metadata"]["uid"], True)
    pod = dep["spec"]["template"]
    assert pod["metadata"]["labels"][POOL_LABEL] == "lift-a"
    assert dep["spec"]["selector"]["matchLabels"] == {POOL_LABEL: "lift-a"}
    container = pod["spec"]["containers"][0]
    env = {e["name"]: e for e in container["env"]}
    assert env["COBALT_TASK"]["value"] == "lift" and env["COBALT_REGION"]["value"] == "eu"
    assert env["COBALT_SLOTS"]["value"] == "2" and env["COBALT_REDIS_URL"]["value"] == redis_url
    assert env["COBALT_POD_NAME"]["valueFrom"]["fieldRef"]["fieldPath"] == "metadata.name"
    assert container["resources"]["limits"]["nvidia.com/gpu"] == 1
    assert pod["spec"]["securityContext"]["runAsNonRoot"] is True
    # kopf holds its finalizer; the timer writes status.
    cr = eventually(lambda: (c := cluster.get("cobalt.dev/v1alpha1/teleoppools", NS, "lift-a"))
                    and c.get("status", {}).get("desiredWorkers") is not None and c)
    assert "cobalt.dev/finalizer" in cr["metadata"]["finalizers"]
    assert cr["status"]["desiredWorkers"] == 2 and cr["status"]["workers"] == 2


def test_adopts_an_existing_deployment(cluster: Cluster, operator: Operator, redis_url: str) -> None:
    cluster.api("POST", f"/apis/apps/v1/namespaces/{NS}/deployments", {
        "apiVersion": "apps/v1", "kind": "Deployment",
        "metadata": {"name": "push-a-workers", "labels": {"team": "x"}},
        "spec": {"replicas": 3, "selector": {"matchLabels": {POOL_LABEL: "push-a"}},
                 "template": {"metadata": {"labels": {POOL_LABEL: "push-a"}},
                              "spec": {"containers": [{"name": "old", "image": "old"}]}}}})
    pool = make_pool(cluster, "push-a", "push", "eu", minWorkers=1, maxWorkers=5)

    def adopted() -> bool:
        dep = cluster.get(DEP, NS, "push-a-workers") or {}
        refs = dep.get("metadata", {}).get("ownerReferences") or []
        return any(r["uid"] == pool["metadata"]["uid"] for r in refs)

    eventually(adopted)
    dep = cluster.get(DEP, NS, "push-a-workers")
    assert dep is not None
    assert dep["spec"]["template"]["spec"]["containers"][0]["name"] == "worker"
    assert dep["spec"]["replicas"] == 3  # the timer owns replicas; 3 > desired waits out the delay


def test_scales_up_within_one_period_and_respects_max(
    cluster: Cluster, operator: Operator, redis_url: str
) -> None:
    r = redis.Redis.from_url(redis_url)
    reg, keys = Registry(r), PoolKeys("stack", "eu")
    make_pool(cluster, "stack-a", "stack", "eu", maxWorkers=4)
    eventually(lambda: replicas(cluster, "stack-a") == 1)
    add_worker(cluster, reg, keys, "stack-a", "w0")
    for i in range(6):  # 2 assigned, 4 queued -> ceil(6/2) = 3
        reg.claim(keys, f"s{i}")
    t0 = time.monotonic()
    eventually(lambda: replicas(cluster, "stack-a") == 3, timeout=3)
    assert time.monotonic() - t0 < 0.4 + 0.6  # one timer period (+ request latency)
    for i in range(6, 40):  # far beyond max
        reg.claim(keys, f"s{i}")
    eventually(lambda: replicas(cluster, "stack-a") == 4)
    cr = eventually(lambda: (c := cluster.get("cobalt.dev/v1alpha1/teleoppools", NS, "stack-a"))
                    and c["status"].get("conditions") and c["status"]["queued"] == 38 and c)
    time.sleep(0.9)  # two more ticks: still at max
    assert replicas(cluster, "stack-a") == 4
    cr = cluster.get("cobalt.dev/v1alpha1/teleoppools", NS, "stack-a")
    assert cr is not None
    assert cr["status"]["desiredWorkers"] == 4 and cr["status"]["lastScaleReason"] == "scale-up"
    at_max = {c["type"]: c for c in cr["status"]["conditions"]}["AtMaxWorkers"]
    assert at_max["status"] == "True"
    events = [e for e in cluster.items("v1/events", NS)
              if e.get("involvedObject", {}).get("name") == "stack-a" and e.get("reason") == "ScaleUp"]
    assert len(events) >= 2 and "1 -> 3" in events[0]["message"]


def test_scale_down_waits_for_the_delay_then_drains_only_idle_workers(
    cluster: Cluster, operator: Operator, redis_url: str
) -> None:
    r = redis.Redis.from_url(redis_url)
    reg, keys = Registry(r), PoolKeys("wipe", "eu")
    make_pool(cluster, "wipe-a", "wipe", "eu", minWorkers=1, scaleDownDelaySeconds=2)
    eventually(lambda: replicas(cluster, "wipe-a") == 1)
    pods = {w: add_worker(cluster, reg, keys, "wipe-a", w) for w in ("w0", "w1", "w2")}
    held = {}
    for i in range(6):  # fills all three (packed: w0, w1, w2 in turn)
        held[f"s{i}"] = reg.claim(keys, f"s{i}").worker
    eventually(lambda: replicas(cluster, "wipe-a") == 3)
    # Everyone leaves except one session on w0 and one on w1: demand ceil(2/2) = 1, but 2 are busy.
    keep = [next(s for s, w in held.items() if w == "w0"), next(s for s, w in held.items() if w == "w1")]
    for s in held:
        if s not in keep:
            reg.release(keys, s)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.4:  # inside the 2 s delay: nothing happens
        assert replicas(cluster, "wipe-a") == 3 and not r.smembers(keys.draining)
        time.sleep(0.1)
    eventually(lambda: replicas(cluster, "wipe-a") == 2, timeout=3)
    assert time.monotonic() - t0 >= 2.0
    assert r.smembers(keys.draining) == {b"w2"}  # only the idle worker
    eventually(lambda: cost(cluster, pods["w2"]) is not None and cost(cluster, pods["w0"]) is not None)
    assert cost(cluster, pods["w2"]) < cost(cluster, pods["w0"])
    assert cost(cluster, pods["w2"]) < cost(cluster, pods["w1"])
    time.sleep(2.5)  # another full delay: the two busy workers are never cut
    assert replicas(cluster, "wipe-a") == 2
    assert r.smembers(keys.draining) == {b"w2"}
    # The last session on w1 leaves: now w1 is idle and may go, never below minWorkers.
    reg.release(keys, keep[1])
    eventually(lambda: replicas(cluster, "wipe-a") == 1, timeout=4)
    assert r.smembers(keys.draining) == {b"w1", b"w2"}
    assert cost(cluster, pods["w1"]) is not None
    eventually(lambda: cost(cluster, pods["w1"]) < cost(cluster, pods["w0"]))
    events = [e["message"] for e in cluster.items("v1/events", NS)
              if e.get("involvedObject", {}).get("name") == "wipe-a" and e.get("reason") == "ScaleDown"]
    assert any("3 -> 2" in m and "w2" in m for m in events)


def test_a_session_claimed_while_the_operator_decides_is_not_drained(
    cluster: Cluster, operator: Operator, redis_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Issue 17's drain race, made to happen every time: the operator reads Redis (both spare
    workers idle), then a gateway claims a slot on one of them, then the operator drains. The
    drain-if-idle script refuses the busy worker: it is not draining, its pod keeps a busy cost,
    and replicas drop only by the worker that really drained."""
    r = redis.Redis.from_url(redis_url)
    reg, keys = Registry(r), PoolKeys("race", "eu")
    make_pool(cluster, "race-a", "race", "eu", minWorkers=1, slotsPerWorker=1, scaleDownDelaySeconds=0)
    eventually(lambda: replicas(cluster, "race-a") == 1)
    pods = {w: add_worker(cluster, reg, keys, "race-a", w, slots=1) for w in ("w0", "w1", "w2")}
    reg.claim(keys, "a")  # w0 busy: demand 1 session on 1-slot workers
    claimed: list[str] = []
    real_status = AsyncRegistry.status

    async def status_then_claim(self: AsyncRegistry, pool: PoolKeys) -> Any:
        seen = await real_status(self, pool)
        if pool == keys and not claimed:  # a gateway's claim lands right after the operator's read
            claimed.append((await self.claim(pool, "late", placement="packed")).worker)
        return seen

    # Patch the registry first: were replicas raised first, a tick could see 3 replicas for a demand
    # of 1 and drain both idle workers before any claim, and the late claim would only queue.
    monkeypatch.setattr(AsyncRegistry, "status", status_then_claim)
    cluster.api("PATCH", f"/apis/apps/v1/namespaces/{NS}/deployments/race-a-workers",
                {"spec": {"replicas": 3}})
    eventually(lambda: claimed and replicas(cluster, "race-a") == 2, timeout=10)
    late = claimed[0]
    assert late in ("w1", "w2")
    other = ({"w1", "w2"} - {late}).pop()
    assert r.smembers(keys.draining) == {other.encode()}  # the late session's worker was refused
    eventually(lambda: cost(cluster, pods[late]) is not None and cost(cluster, pods[other]) is not None)
    assert cost(cluster, pods[other]) < cost(cluster, pods[late])  # the ReplicaSet removes `other`
    eventually(lambda: cost(cluster, pods[late]) == 100)  # next tick: a busy pod's cost
    time.sleep(1.0)  # more ticks: both busy workers stay
    assert replicas(cluster, "race-a") == 2 and reg.status(keys).used == 2
    cluster.api("DELETE", f"{POOLS}/race-a")  # fewer timers for the tests after this one


def marks(cluster: Cluster, pod: str) -> tuple[str | None, str | None, str | None]:
    meta = (cluster.get("v1/pods", NS, pod) or {}).get("metadata", {})
    ann, lab = meta.get("annotations") or {}, meta.get("labels") or {}
    return ann.get(SAFE_TO_EVICT), ann.get(DO_NOT_DISRUPT), lab.get(BUSY_LABEL)


def test_busy_worker_pods_are_marked_not_evictable_and_idle_ones_are_not(
    cluster: Cluster, operator: Operator, redis_url: str
) -> None:
    """What the cluster autoscaler, Karpenter and the busy-worker PDB (chart) read: a pod holding a
    session carries safe-to-evict=false, do-not-disrupt=true and cobalt.dev/busy=true; once its
    session leaves, all three are gone, so node drains and consolidation may move it."""
    r = redis.Redis.from_url(redis_url)
    reg, keys = Registry(r), PoolKeys("evict", "eu")
    make_pool(cluster, "evict-a", "evict", "eu", minWorkers=2, maxWorkers=2)
    eventually(lambda: replicas(cluster, "evict-a") == 2)
    pods = {w: add_worker(cluster, reg, keys, "evict-a", w) for w in ("w0", "w1")}
    assert reg.claim(keys, "s").worker == "w0"
    eventually(lambda: marks(cluster, pods["w0"]) == ("false", "true", "true"))
    eventually(lambda: cost(cluster, pods["w1"]) == 0)
    assert marks(cluster, pods["w1"]) == (None, None, None)
    reg.release(keys, "s")
    eventually(lambda: marks(cluster, pods["w0"]) == (None, None, None))
    assert cost(cluster, pods["w0"]) == 0
    cluster.api("DELETE", f"{POOLS}/evict-a")


def rollout(cluster: Cluster, pool: str) -> list[str]:
    """Stands in for the Deployment and ReplicaSet controllers on a template change (the emulator
    runs none): every pod the Deployment's selector still matches runs the old template, and a
    real rollout replaces all of them. Deletes those pods; returns their names."""
    dep = cluster.get(DEP, NS, f"{pool}-workers")
    assert dep is not None
    selector = dep["spec"]["selector"]["matchLabels"]
    gone = []
    for pod in list(cluster.items("v1/pods", NS)):
        labels = pod["metadata"].get("labels") or {}
        if all(labels.get(k) == v for k, v in selector.items()):
            cluster.api("DELETE", f"/api/v1/namespaces/{NS}/pods/{pod['metadata']['name']}")
            gone.append(pod["metadata"]["name"])
    return gone


def test_a_template_change_reaches_only_idle_workers(
    cluster: Cluster, operator: Operator, redis_url: str
) -> None:
    """Issue 17: `helm upgrade` with a new worker image rolled every worker and killed a live
    session. Now the operator first drains the busy worker (no new sessions there) and takes its
    pod out of the Deployment's selector, so the rollout replaces only idle pods; the old pod
    finishes its session and the operator deletes it once empty."""
    r = redis.Redis.from_url(redis_url)
    reg, keys = Registry(r), PoolKeys("roll", "eu")
    make_pool(cluster, "roll-a", "roll", "eu", minWorkers=2, maxWorkers=3)
    eventually(lambda: replicas(cluster, "roll-a") == 2)
    pods = {w: add_worker(cluster, reg, keys, "roll-a", w) for w in ("w0", "w1")}
    assert reg.claim(keys, "live").worker == "w0"
    eventually(lambda: cost(cluster, pods["w0"]) == 100)
    cluster.api("PATCH", f"{POOLS}/roll-a", {"spec": {"template": {"image": "worker:v2"}}})

    def image() -> str:
        dep = cluster.get(DEP, NS, "roll-a-workers") or {}
        containers = dep.get("spec", {}).get("template", {}).get("spec", {}).get("containers", [{}])
        return str(containers[0].get("image"))

    eventually(lambda: image() == "worker:v2")
    old = cluster.get("v1/pods", NS, pods["w0"])
    assert old is not None
    labels = old["metadata"].get("labels") or {}
    assert labels.get(POOL_LABEL) is None and labels.get(RETIRED_LABEL) == "roll-a"
    assert r.sismember(keys.draining, "w0") and not r.sismember(keys.draining, "w1")
    assert rollout(cluster, "roll-a") == [pods["w1"]]  # the idle one is replaced, the busy one is not
    assert cluster.get("v1/pods", NS, pods["w0"]) is not None
    add_worker(cluster, reg, keys, "roll-a", "w2")  # a new-template worker comes up
    assert reg.claim(keys, "new").worker != "w0"  # new sessions go to new-template workers
    assert reg.claim(keys, "live").worker == "w0"  # the live session is where it was
    time.sleep(1.0)
    assert cluster.get("v1/pods", NS, pods["w0"]) is not None  # never while it holds a session
    reg.release(keys, "live")
    eventually(lambda: cluster.get("v1/pods", NS, pods["w0"]) is None)  # empty: now it goes
    cluster.api("DELETE", f"{POOLS}/roll-a")


def test_second_region_scales_independently(cluster: Cluster, operator: Operator, redis_url: str) -> None:
    r = redis.Redis.from_url(redis_url)
    reg = Registry(r)
    make_pool(cluster, "lift-eu", "lift", "eu2")
    make_pool(cluster, "lift-us", "lift", "us2")
    eventually(lambda: replicas(cluster, "lift-eu") == 1 and replicas(cluster, "lift-us") == 1)
    add_worker(cluster, reg, PoolKeys("lift", "eu2"), "lift-eu", "w0")
    for i in range(8):
        reg.claim(PoolKeys("lift", "eu2"), f"s{i}")
    eventually(lambda: replicas(cluster, "lift-eu") == 4)
    time.sleep(0.9)
    assert replicas(cluster, "lift-us") == 1


def test_deleting_the_pool_cleans_up(cluster: Cluster, operator: Operator, redis_url: str) -> None:
    pool = make_pool(cluster, "gone-a", "gone", "eu")
    eventually(lambda: replicas(cluster, "gone-a") == 1)
    dep = cluster.get(DEP, NS, "gone-a-workers")
    assert dep is not None and dep["metadata"]["ownerReferences"][0]["uid"] == pool["metadata"]["uid"]
    cluster.api("DELETE", f"{POOLS}/gone-a")
    eventually(lambda: cluster.get(DEP, NS, "gone-a-workers") is None)
    eventually(lambda: cluster.get(CRS, NS, "gone-a") is None)


def verb(request: Any) -> str:
    method = str(request.method.value if hasattr(request.method, "value") else request.method).upper()
    if method == "GET":
        if request.name is not None:
            return "get"
        return "watch" if str(request.params.get("watch", "")).lower() in ("true", "1") else "list"
    return {"POST": "create", "PATCH": "patch", "PUT": "update", "DELETE": "delete"}[method]


def used_verbs(requests: list[Any]) -> dict[tuple[str, str], set[str]]:
    """(apiGroup, resource[/subresource]) -> verbs, for what the operator itself sent."""
    used: dict[tuple[str, str], set[str]] = {}
    for req in requests:
        agent = req.headers.get("User-Agent", "")
        if not (agent.startswith("kopf/") or agent.startswith("cobalt-operator")):
            continue
        if req.resource is None or not req.resource.plural:  # discovery: allowed to everyone
            continue
        resource = req.resource.plural + (f"/{req.subresource}" if req.subresource else "")
        used.setdefault((req.resource.group, resource), set()).add(verb(req))
    return used


def test_operator_traffic_stays_within_the_rbac_rules(cluster: Cluster, operator: Operator) -> None:
    """Runs last in this module: every request the operator sent above maps onto rbac.RULES."""
    used = used_verbs(cluster.requests())
    assert used, "no operator traffic recorded"
    for key, verbs in used.items():
        assert key in rbac.RULES, f"operator used {key} {verbs}, which rbac.RULES does not grant"
        assert verbs <= rbac.RULES[key], f"{key}: used {verbs}, granted {set(rbac.RULES[key])}"
    # ...and nothing is granted that the operator never used (least privilege).
    assert {k: set(v) for k, v in rbac.RULES.items()} == used


@pytest.fixture(autouse=True)
def _operator_alive(operator: Operator) -> None:
    assert operator.error is None, f"kopf died: {operator.error!r}"


@pytest.fixture(autouse=True)
def _pools_deleted_after_each_test(cluster: Cluster, operator: Operator) -> Iterator[None]:
    """Delete the pools a test left behind, through the operator as a user would: the operator and
    the emulator share this process, and every live pool's 0.4 s timer kept running for the rest of
    the module, each later test slower than the one before (a test's own pools are unaffected)."""
    yield
    names = [p["metadata"]["name"] for p in cluster.items(CRS, NS)]
    for name in names:
        cluster.api("DELETE", f"{POOLS}/{name}")
    eventually(lambda: not any(cluster.get(CRS, NS, n) for n in names), 30)

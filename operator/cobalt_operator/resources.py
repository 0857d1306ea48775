"""Pure builders for the Kubernetes objects the operator owns, and for a pool's status.

No API calls here: `handlers` sends what these functions return, and the tests read them directly.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from cobalt_operator.policy import Decision, PoolSpec, deletion_cost
from cobalt_operator.rbac import GROUP, KIND, VERSION

POOL_LABEL = f"{GROUP}/pool"
TASK_LABEL = f"{GROUP}/task"
REGION_LABEL = f"{GROUP}/region"
TEMPLATE_HASH = f"{GROUP}/template-hash"
DELETION_COST = "controller.kubernetes.io/pod-deletion-cost"
SAFE_TO_EVICT = "cluster-autoscaler.kubernetes.io/safe-to-evict"
DO_NOT_DISRUPT = "karpenter.sh/do-not-disrupt"
BUSY_LABEL = f"{GROUP}/busy"  # the chart's worker PDB (maxUnavailable 0) selects pods with it
RETIRED_LABEL = f"{GROUP}/retired-from"  # a busy old-template pod taken out of its Deployment
WORKER_METRICS_PORT = 9100
DEFAULT_IMAGE = "ghcr.io/cobalt-teleop/worker:0.1.0"  # = the CRD's default: a pinned tag, never :latest
# A pool that names no resources still gets requests (schedulable, not BestEffort-evicted first)
# and a memory limit (a leaking renderer is restarted, not the node's other pods starved).
DEFAULT_RESOURCES = {"requests": {"cpu": "1", "memory": "1Gi"}, "limits": {"memory": "4Gi"}}


def pool_spec(spec: Mapping[str, Any]) -> PoolSpec:
    """The policy's knobs from a TeleopPool spec (defaults mirror the CRD's, for servers that skip them)."""
    return PoolSpec(
        slots_per_worker=int(spec.get("slotsPerWorker", 4)),
        min_workers=int(spec.get("minWorkers", 1)),
        max_workers=int(spec.get("maxWorkers", 10)),
        buffer=int(spec.get("bufferSlots", 0)),
        scale_down_delay_s=float(spec.get("scaleDownDelaySeconds", 120)),
    )


def deployment_name(pool: str) -> str:
    return f"{pool}-workers"


def worker_labels(pool: str, spec: Mapping[str, Any], release: str = "") -> dict[str, str]:
    """`release` (the operator's COBALT_RELEASE) lets the chart's NetworkPolicies pick this release's
    workers only: any pod can claim component=worker, not a release's pool."""
    labels = {
        "app.kubernetes.io/name": "cobalt-worker",
        "app.kubernetes.io/component": "worker",
        "app.kubernetes.io/managed-by": "cobalt-operator",
        POOL_LABEL: pool,
        TASK_LABEL: str(spec["task"]),
        REGION_LABEL: str(spec["region"]),
    }
    if release:
        labels["app.kubernetes.io/instance"] = release
    return labels


def owner_reference(name: str, uid: str) -> dict[str, Any]:
    return {
        "apiVersion": f"{GROUP}/{VERSION}",
        "kind": KIND,
        "name": name,
        "uid": uid,
        "controller": True,
        "blockOwnerDeletion": True,
    }


def worker_env(spec: Mapping[str, Any], redis_url: str, redis_secret: str = "") -> list[dict[str, Any]]:
    """The worker's configuration; the pod name comes from the downward API (the registry's `pod` field).
    `redis_secret` names the Secret (key `password`) with Redis' password: read by the kubelet, never
    copied into the Deployment."""
    base: list[dict[str, Any]] = [
        {"name": "COBALT_TASK", "value": str(spec["task"])},
        {"name": "COBALT_REGION", "value": str(spec["region"])},
        {"name": "COBALT_SLOTS", "value": str(pool_spec(spec).slots_per_worker)},
        {"name": "COBALT_REDIS_URL", "value": redis_url},
        {"name": "COBALT_POD_NAME", "valueFrom": {"fieldRef": {"fieldPath": "metadata.name"}}},
        {"name": "COBALT_METRICS_PORT", "value": str(WORKER_METRICS_PORT)},
    ]
    if redis_secret:
        ref = {"secretKeyRef": {"name": redis_secret, "key": "password"}}
        base.append({"name": "COBALT_REDIS_PASSWORD", "valueFrom": ref})
    ours = {e["name"] for e in base}
    extra = [dict(e) for e in spec.get("template", {}).get("env", []) if e.get("name") not in ours]
    return base + extra


def worker_probes() -> dict[str, Any]:
    """The worker's probes, on its metrics port (worker.health). Startup: up to 5 min for the model
    compile, the GL context and the first registration. Liveness (the tick loop goes round, Redis or
    not; the worker itself says no after 30 s stuck): a hung renderer is restarted within ~1 min.
    Readiness (registered and ticking): what a rollout waits for before it retires an old worker."""

    def get(path: str) -> dict[str, Any]:
        return {"httpGet": {"path": path, "port": "metrics"}, "timeoutSeconds": 5}

    return {
        "startupProbe": {**get("/livez"), "periodSeconds": 5, "failureThreshold": 60},
        "livenessProbe": {**get("/livez"), "periodSeconds": 10, "failureThreshold": 3},
        "readinessProbe": {**get("/readyz"), "periodSeconds": 5, "failureThreshold": 2},
    }


JOURNAL_DIR = "/var/lib/cobalt/data"  # emptyDir: outlives a crashed container; its restart finishes journals
STORE_DIR = "/var/lib/cobalt/store"  # storage.pvc mount
# The root filesystem is read-only: scratch (tempfiles, caches) goes to an emptyDir at /tmp, bounded so
# a runaway cache evicts its own pod rather than filling the node's disk.
SCRATCH_DIR = "/tmp"
SCRATCH_LIMIT = "2Gi"


def storage_volumes(container: dict[str, Any], storage: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Mount the journal and scratch emptyDirs (and the storage PVC) into `container`, point its env at
    them, and return the pod's volumes: everything the worker writes lands on one of them
    (tests/integration/test_pod_security.py runs a worker with only these writable). Storage
    settings in the template's env win over these defaults."""
    volumes: list[dict[str, Any]] = [
        {"name": "journal", "emptyDir": {}},
        {"name": "tmp", "emptyDir": {"sizeLimit": SCRATCH_LIMIT}},
    ]
    mounts = [{"name": "journal", "mountPath": JOURNAL_DIR}, {"name": "tmp", "mountPath": SCRATCH_DIR}]
    env = [
        {"name": "COBALT_DATA_DIR", "value": JOURNAL_DIR},
        {"name": "TMPDIR", "value": SCRATCH_DIR},
        # Mesa's shader cache and Warp's compiled kernels (worth keeping across container restarts:
        # an emptyDir outlives them); the home directory is on the read-only root.
        {"name": "XDG_CACHE_HOME", "value": f"{SCRATCH_DIR}/cache"},
    ]
    url = str(storage.get("url", ""))
    if storage.get("pvc"):
        volumes.append({"name": "store", "persistentVolumeClaim": {"claimName": str(storage["pvc"])}})
        mounts.append({"name": "store", "mountPath": STORE_DIR})
        url = url or f"file://{STORE_DIR}"
    if url:
        env.append({"name": "COBALT_STORAGE_URL", "value": url})
    if storage.get("credentialsSecret"):
        container["envFrom"] = [{"secretRef": {"name": str(storage["credentialsSecret"])}}]
    have = {e["name"] for e in container["env"]}
    container["env"] = container["env"] + [e for e in env if e["name"] not in have]
    container["volumeMounts"] = mounts
    return volumes


def pod_template(
    pool: str, spec: Mapping[str, Any], redis_url: str, redis_secret: str = "", release: str = ""
) -> dict[str, Any]:
    tpl = spec.get("template", {})
    ps = pool_spec(spec)
    container: dict[str, Any] = {
        "name": "worker",
        "image": tpl.get("image", DEFAULT_IMAGE),
        "imagePullPolicy": tpl.get("imagePullPolicy", "IfNotPresent"),
        "command": ["python", "-m", "worker", "--task", str(spec["task"]), "--region", str(spec["region"]),
                    "--slots", str(ps.slots_per_worker)],
        "env": worker_env(spec, redis_url, redis_secret),
        "ports": [{"name": "metrics", "containerPort": WORKER_METRICS_PORT}],
        **worker_probes(),
        "securityContext": {
            "allowPrivilegeEscalation": False,
            "readOnlyRootFilesystem": True,
            "capabilities": {"drop": ["ALL"]},
        },
    }
    container["resources"] = tpl.get("resources") or DEFAULT_RESOURCES
    volumes = storage_volumes(container, tpl.get("storage", {}))
    pod_spec: dict[str, Any] = {
        "containers": [container],
        "volumes": volumes,
        "automountServiceAccountToken": False,  # workers never call the Kubernetes API
        # a draining worker exits once its last session leaves; give sessions time to finish.
        "terminationGracePeriodSeconds": int(tpl.get("terminationGracePeriodSeconds", 300)),
        "securityContext": {"runAsNonRoot": True, "runAsUser": 10001, "runAsGroup": 10001,
                            "fsGroup": 10001, "seccompProfile": {"type": "RuntimeDefault"}},
    }
    for key in ("nodeSelector", "tolerations", "serviceAccountName", "priorityClassName", "runtimeClassName",
                "affinity", "topologySpreadConstraints"):
        if key in tpl:
            pod_spec[key] = tpl[key]
    labels = worker_labels(pool, spec, release)
    annotations = {"prometheus.io/scrape": "true", "prometheus.io/port": str(WORKER_METRICS_PORT)}
    return {"metadata": {"labels": labels, "annotations": annotations}, "spec": pod_spec}


def deployment(
    pool: str, namespace: str, uid: str, spec: Mapping[str, Any], redis_url: str, replicas: int,
    redis_secret: str = "", release: str = "",
) -> dict[str, Any]:
    """The worker Deployment of one pool, owned by its TeleopPool."""
    labels = worker_labels(pool, spec, release)
    template = pod_template(pool, spec, redis_url, redis_secret, release)
    return {
        "apiVersion": "apps/v1",
        "kind": "Deployment",
        "metadata": {
            "name": deployment_name(pool),
            "namespace": namespace,
            "labels": labels,
            "annotations": {TEMPLATE_HASH: template_hash(template)},
            "ownerReferences": [owner_reference(pool, uid)],
        },
        "spec": {
            "replicas": replicas,
            "selector": {"matchLabels": {POOL_LABEL: pool}},
            # new pods come up before old ones go: a rollout never drops capacity.
            "strategy": {"type": "RollingUpdate", "rollingUpdate": {"maxSurge": 1, "maxUnavailable": 0}},
            "template": template,
        },
    }


def adoption_patch(
    pool: str, uid: str, spec: Mapping[str, Any], redis_url: str, existing: Mapping[str, Any],
    redis_secret: str = "", release: str = "",
) -> dict[str, Any]:
    """Take over an existing Deployment: owner, labels, template; keep its replicas (the timer owns
    them) and its selector (immutable): the template keeps carrying the selector's labels."""
    meta = existing.get("metadata", {})
    refs = [r for r in meta.get("ownerReferences") or [] if r.get("uid") != uid and not r.get("controller")]
    template = pod_template(pool, spec, redis_url, redis_secret, release)
    selector = (existing.get("spec", {}).get("selector") or {}).get("matchLabels") or {}
    template["metadata"]["labels"] = {**selector, **template["metadata"]["labels"]}
    owners = [*refs, owner_reference(pool, uid)]
    return {
        "metadata": {"labels": worker_labels(pool, spec, release), "ownerReferences": owners,
                     "annotations": {TEMPLATE_HASH: template_hash(template)}},
        "spec": {"template": template},
    }


def pod_marks_patch(meta: Mapping[str, Any], used: int, draining: bool) -> dict[str, Any] | None:
    """The merge patch that marks a worker pod for what it holds now, or None if it already is.

    Busy (a live session): not evictable by the cluster autoscaler or Karpenter, labelled for the
    PDB that refuses node-drain evictions, and the highest deletion cost. Idle: none of those (a
    node drain or consolidation may move it), cost 0, or -1000 once drained (deleted first)."""
    busy = used > 0
    want_ann: dict[str, str | None] = {
        DELETION_COST: str(deletion_cost(used, draining)),
        SAFE_TO_EVICT: "false" if busy else None,
        DO_NOT_DISRUPT: "true" if busy else None,
    }
    want_lab: dict[str, str | None] = {BUSY_LABEL: "true" if busy else None}
    have_ann, have_lab = meta.get("annotations") or {}, meta.get("labels") or {}
    ann = {k: v for k, v in want_ann.items() if have_ann.get(k) != v}
    lab = {k: v for k, v in want_lab.items() if have_lab.get(k) != v}
    if not ann and not lab:
        return None
    return {"metadata": {**({"annotations": ann} if ann else {}), **({"labels": lab} if lab else {})}}


def retire_patch(pool: str) -> dict[str, Any]:
    """Take a pod out of its Deployment's selector (the ReplicaSet orphans it, never deletes it) and
    remember its pool, so it can finish its sessions under the old template and go when empty."""
    return {"metadata": {"labels": {POOL_LABEL: None, RETIRED_LABEL: pool}}}


def template_hash(template: Mapping[str, Any]) -> str:
    """A digest of what we render: compared instead of the live template, which servers default."""
    return hashlib.sha256(json.dumps(template, sort_keys=True).encode()).hexdigest()[:16]


def needs_adoption(existing: Mapping[str, Any], uid: str, patch: Mapping[str, Any]) -> bool:
    meta = existing.get("metadata", {})
    owned = any(r.get("uid") == uid for r in meta.get("ownerReferences") or [])
    current = (meta.get("annotations") or {}).get(TEMPLATE_HASH)
    return not owned or current != patch["metadata"]["annotations"][TEMPLATE_HASH]


def condition(type_: str, ok: bool, reason: str, message: str, now: str,
              old: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """A status condition whose lastTransitionTime moves only when its status flips."""
    status = "True" if ok else "False"
    prev = next((c for c in old if c.get("type") == type_), None)
    since = prev.get("lastTransitionTime", now) if prev and prev.get("status") == status else now
    return {"type": type_, "status": status, "reason": reason, "message": message,
            "lastTransitionTime": since}


def set_condition(old: Mapping[str, Any], type_: str, ok: bool, reason: str, message: str,
                  now: str) -> list[dict[str, Any]]:
    """The status conditions with one condition set and the others kept (for ticks that stop early)."""
    kept = [dict(c) for c in old.get("conditions") or [] if c.get("type") != type_]
    return [*kept, condition(type_, ok, reason, message, now, old.get("conditions") or [])]


def condition_is(old: Mapping[str, Any], type_: str, status: str) -> bool:
    return any(c.get("type") == type_ and c.get("status") == status for c in old.get("conditions") or [])


def duplicate_of(name: str, claims: Iterable[tuple[str, str]]) -> str | None:
    """Pools claiming one task+region: the oldest (creationTimestamp, then name) owns it. Returns
    the owner when it is another pool (this one must not scale), else None."""
    entries = sorted(claims)
    if not entries:
        return None
    owner = entries[0][1]
    return None if owner == name else owner


def pool_status(
    decision: Decision,
    *,
    replicas: int,
    ready: int,
    slots_total: int,
    slots_used: int,
    queued: int,
    now: str,
    old: Mapping[str, Any],
    running: int | None = None,
) -> dict[str, Any]:
    """The TeleopPool status after one evaluation."""
    old_conditions = old.get("conditions") or []
    status: dict[str, Any] = {
        "workers": replicas,
        "runningWorkers": running,
        "readyWorkers": ready,
        "slotsTotal": slots_total,
        "slotsUsed": slots_used,
        "queued": queued,
        "desiredWorkers": decision.desired,
        "lastScaleTime": old.get("lastScaleTime"),
        "lastScaleReason": old.get("lastScaleReason"),
        "conditions": [
            condition("Ready", ready >= replicas,
                      "WorkersRegistered" if ready >= replicas else "WorkersStarting",
                      f"{ready}/{replicas} workers registered", now, old_conditions),
            condition("AtMaxWorkers", decision.reason == "at-max", decision.reason,
                      "demand exceeds maxWorkers" if decision.reason == "at-max" else "demand within limits",
                      now, old_conditions),
            condition("RedisReachable", True, "DemandRead", "demand read from Redis", now, old_conditions),
            condition("Conflict", False, "OwnsTaskRegion", "no other pool serves this task and region",
                      now, old_conditions),
        ],
    }
    if decision.reason in ("scale-up", "scale-down"):
        status["lastScaleTime"] = now
        status["lastScaleReason"] = decision.reason
    return {k: v for k, v in status.items() if v is not None}

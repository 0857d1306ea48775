"""kopf handlers for TeleopPool: the thin shell around policy.ScalingPolicy.

Run with `kopf run --standalone -n <namespace> -m cobalt_operator.handlers` (one replica; see
docs/operations.md for peering). Each timer tick moves data only: demand from Redis (the registry),
the Deployment's replicas and the pool's pods from Kubernetes, into the policy; its decision back
out as draining marks, pod-deletion-cost annotations, replicas, an event, metrics and status.
Every step is idempotent, so a tick that fails half-way is repaired by the next one.

Environment: COBALT_REDIS_URL (the operator's Redis), COBALT_WORKER_REDIS_URL (what workers get;
defaults to the same), COBALT_OPERATOR_INTERVAL (timer seconds, default 5),
COBALT_OPERATOR_METRICS_PORT (0 = no metrics server; default 8080).
"""

from __future__ import annotations

import datetime
import logging
import os
import time
from collections.abc import Awaitable, Callable
from typing import Any

import kopf
from prometheus_client import start_http_server
from redis.exceptions import RedisError

from cobalt_operator import metrics, resources
from cobalt_operator.kube import Kube, connect
from cobalt_operator.policy import ScalingPolicy
from cobalt_operator.rbac import GROUP, PLURAL, VERSION
from cobalt_operator.resources import (
    POOL_LABEL,
    REGION_LABEL,
    RETIRED_LABEL,
    TASK_LABEL,
    adoption_patch,
    deployment,
    deployment_name,
    duplicate_of,
    needs_adoption,
    pod_marks_patch,
    pool_spec,
    pool_status,
    retire_patch,
    set_condition,
)
from protocol.bus import connect_async
from protocol.keys import POOLS, PoolKeys
from protocol.registry import AsyncRegistry, PoolStatus

INTERVAL = float(os.environ.get("COBALT_OPERATOR_INTERVAL", "5"))
# Two releases in one namespace: each operator handles only its own release's pools (the chart
# sets COBALT_RELEASE and labels its pools app.kubernetes.io/instance=<release>).
RELEASE = os.environ.get("COBALT_RELEASE", "")
SELECT = {"app.kubernetes.io/instance": RELEASE} if RELEASE else None
FINALIZER = f"{GROUP}/finalizer"
_metrics_started = False


def _redis_url() -> str:
    return os.environ.get("COBALT_REDIS_URL", "redis://localhost:6379/0")


def _worker_redis_url() -> str:
    return os.environ.get("COBALT_WORKER_REDIS_URL", _redis_url())


def _worker_redis_secret() -> str:
    """Secret (key `password`) the worker pods read Redis' password from; empty: no password."""
    return os.environ.get("COBALT_WORKER_REDIS_SECRET", "")


def _now_iso() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


@kopf.on.login()
def login(**kwargs: Any) -> kopf.ConnectionInfo | None:
    """kopf's own minimal logins read $KUBECONFIG when called (the client libraries read it at import)."""
    return kopf.login_with_service_account(**kwargs) or kopf.login_with_kubeconfig(**kwargs)


@kopf.on.startup()
async def startup(settings: kopf.OperatorSettings, memo: kopf.Memo, **_: Any) -> None:
    global _metrics_started
    # Exact namespaces only: no cluster-wide namespace/CRD scans, so a namespaced Role suffices.
    settings.scanning.disabled = True
    settings.persistence.finalizer = FINALIZER
    settings.persistence.progress_storage = kopf.AnnotationsProgressStorage(prefix=GROUP)
    settings.persistence.diffbase_storage = kopf.AnnotationsDiffBaseStorage(prefix=GROUP)
    settings.posting.level = logging.WARNING  # events: our scale decisions and real problems only
    memo.redis = connect_async(_redis_url())
    memo.registry = AsyncRegistry(memo.redis)
    memo.api = await connect()
    memo.kube = Kube(memo.api)
    memo.policies = {}  # pool uid -> ScalingPolicy (the scale-down delay's clock)
    port = int(os.environ.get("COBALT_OPERATOR_METRICS_PORT", "8080"))
    if port and not _metrics_started:
        start_http_server(port)
        _metrics_started = True


@kopf.on.cleanup()
async def cleanup(memo: kopf.Memo, **_: Any) -> None:
    await memo.redis.aclose()
    await memo.api.close()


async def ensure_deployment(
    kube: Kube, name: str, namespace: str, uid: str, spec: dict[str, Any], logger: logging.Logger,
    before_template_change: Callable[[], Awaitable[None]] | None = None,
) -> dict[str, Any]:
    """Create the pool's Deployment at minWorkers, or adopt an existing one. Safe to repeat.
    `before_template_change` runs before a changed template is written (it retires busy pods)."""
    dep_name = deployment_name(name)
    existing = await kube.get_deployment(namespace, dep_name)
    if existing is None:
        body = deployment(name, namespace, uid, spec, _worker_redis_url(), pool_spec(spec).min_workers,
                          _worker_redis_secret(), RELEASE)
        created = await kube.create_deployment(namespace, body)
        if created is not None:
            logger.info("created Deployment %s", dep_name)
            return created
        existing = await kube.get_deployment(namespace, dep_name)  # lost a race: adopt it
        if existing is None:
            raise kopf.TemporaryError("Deployment vanished while adopting it", delay=1)
    patch = adoption_patch(name, uid, spec, _worker_redis_url(), existing, _worker_redis_secret(), RELEASE)
    if needs_adoption(existing, uid, patch):
        if before_template_change is not None:
            await before_template_change()
        await kube.patch_deployment(namespace, dep_name, patch)
        logger.info("adopted/updated Deployment %s", dep_name)
    return existing


@kopf.index(GROUP, VERSION, PLURAL, labels=SELECT)
def pools_by_key(
    name: str, spec: kopf.Spec, meta: kopf.Meta, **_: Any
) -> dict[tuple[str, str], tuple[str, str]]:
    """task+region -> (creationTimestamp, name) of every pool: kopf fills it before any handler runs."""
    created = str(meta.get("creationTimestamp") or "")
    return {(str(spec.get("task")), str(spec.get("region"))): (created, name)}


def _conflict(name: str, spec: kopf.Spec, index: kopf.Index[Any, Any]) -> str | None:
    return duplicate_of(name, index.get((str(spec.get("task")), str(spec.get("region"))), []))


def _mark_conflict(owner: str, body: kopf.Body, status: kopf.Status, patch: kopf.Patch) -> None:
    spec = body.get("spec", {})
    message = f"pool {owner} already serves task {spec.get('task')} in region {spec.get('region')}"
    if not resources.condition_is(dict(status), "Conflict", "True"):
        kopf.event(body, type="Warning", reason="Conflict", message=f"{message}; this pool is not scaled")
    patch.status["conditions"] = set_condition(dict(status), "Conflict", True, "DuplicateTaskRegion",
                                               message, _now_iso())


@kopf.on.resume(GROUP, VERSION, PLURAL, labels=SELECT)
@kopf.on.create(GROUP, VERSION, PLURAL, labels=SELECT)
@kopf.on.update(GROUP, VERSION, PLURAL, field="spec", labels=SELECT)
async def reconcile_deployment(
    name: str, namespace: str, uid: str, spec: kopf.Spec, body: kopf.Body, status: kopf.Status,
    patch: kopf.Patch, memo: kopf.Memo, logger: logging.Logger, pools_by_key: kopf.Index[Any, Any], **_: Any
) -> None:
    if (owner := _conflict(name, spec, pools_by_key)) is not None:
        _mark_conflict(owner, body, status, patch)
        return
    await ensure_deployment(memo.kube, name, namespace, uid, dict(spec), logger,
                            lambda: _retire_busy(memo, name, namespace, spec, logger))
    # The pool exists even before (or without) a worker: gateways offer its region and queue joins
    # there, which is the demand that scales it up from zero. (A worker adds it too when it registers.)
    try:
        await memo.redis.sadd(POOLS, PoolKeys(str(spec["task"]), str(spec["region"])).name)
    except Exception as exc:  # Redis down: the scale timer reports the outage; a worker adds it later
        logger.warning("could not list pool %s:%s in %s: %s", spec["task"], spec["region"], POOLS, exc)


async def _retire_busy(memo: kopf.Memo, name: str, namespace: str, spec: kopf.Spec,
                       logger: logging.Logger) -> None:
    """A template change must reach only idle workers. Before the Deployment's template changes,
    every pod holding a session is drained in Redis (no new sessions: those go to new-template
    workers) and relabelled out of the Deployment's selector, so the rollout cannot delete it (the
    ReplicaSet orphans it and starts a new-template pod instead). `scale` deletes it once empty."""
    pool = PoolKeys(str(spec["task"]), str(spec["region"]))
    demand = await memo.registry.status(pool)
    by_pod = await _pods_of(memo.redis, pool, demand, set())
    busy = {pod for pod, (used, _) in by_pod.items() if used > 0}
    workers = [w.worker for w in demand.workers if w.alive and w.used > 0]
    if workers:
        await memo.registry.retire(pool, workers)
    for pod in await memo.kube.list_pods(namespace, {POOL_LABEL: name}):
        if pod["metadata"]["name"] in busy:
            await memo.kube.patch_pod(namespace, pod["metadata"]["name"], retire_patch(name))
            logger.info("retired busy pod %s: keeps its sessions, goes when empty", pod["metadata"]["name"])


async def _remove_empty_retired(memo: kopf.Memo, retired: list[dict[str, Any]], namespace: str,
                                by_pod: dict[str, tuple[int, bool]], logger: logging.Logger) -> None:
    """Retired (old-template) pods go once their last session has left, or their worker is gone."""
    for pod in retired:
        meta = pod["metadata"]
        if meta.get("deletionTimestamp"):
            continue
        used, draining = by_pod.get(meta["name"], (0, True))
        if used == 0:
            await memo.kube.delete_pod(namespace, meta["name"])
            logger.info("deleted retired pod %s (empty)", meta["name"])
        elif (marks := pod_marks_patch(meta, used, draining)) is not None:
            await memo.kube.patch_pod(namespace, meta["name"], marks)


# kopf's timers need its finalizer on every pool. `helm uninstall` deletes the Role before the
# pools, so the chart's pre-delete hook (cobalt_operator.uninstall) deletes the pools first, while
# this operator can still release them; owner references let GC take the Deployments too.
@kopf.on.delete(GROUP, VERSION, PLURAL, labels=SELECT)
async def delete_pool(
    name: str, namespace: str, uid: str, spec: kopf.Spec, memo: kopf.Memo, logger: logging.Logger, **_: Any
) -> None:
    """Owner references make a real cluster collect the Deployment; delete it explicitly too, since
    not every API server runs a garbage collector (the test emulator has none)."""
    if await memo.kube.delete_deployment(namespace, deployment_name(name)):
        logger.info("deleted Deployment %s", deployment_name(name))
    memo.policies.pop(uid, None)
    metrics.forget(str(spec.get("task")), str(spec.get("region")))


async def _pods_of(
    registry_client: Any, pool: PoolKeys, status: PoolStatus, drained: set[str]
) -> dict[str, tuple[int, bool]]:
    """pod name -> (used slots, draining) for every live worker that told us its pod."""
    alive = [w for w in status.workers if w.alive]
    if not alive:
        return {}
    async with registry_client.pipeline(transaction=False) as pipe:
        for w in alive:
            pipe.hget(pool.worker(w.worker), "pod")
        pods = await pipe.execute()
    out: dict[str, tuple[int, bool]] = {}
    for w, pod in zip(alive, pods, strict=True):
        if pod:
            key = pod.decode() if isinstance(pod, bytes) else str(pod)
            out[key] = (w.used, w.draining or w.worker in drained)
    return out


@kopf.timer(GROUP, VERSION, PLURAL, interval=INTERVAL, backoff=INTERVAL, id="scale", labels=SELECT)
async def scale(spec: kopf.Spec, **kwargs: Any) -> None:
    """The scaling timer; a failed evaluation counts in cobalt_operator_reconcile_errors_total and
    retries after one interval (backoff), not kopf's default 60 s."""
    with metrics.count_errors(str(spec.get("task")), str(spec.get("region"))):
        await _scale(spec=spec, **kwargs)


async def _scale(
    name: str,
    namespace: str,
    uid: str,
    spec: kopf.Spec,
    status: kopf.Status,
    body: kopf.Body,
    patch: kopf.Patch,
    memo: kopf.Memo,
    logger: logging.Logger,
    pools_by_key: kopf.Index[Any, Any],
    **_: Any,
) -> None:
    """One evaluation; a failure retries after one interval (backoff), not kopf's default 60 s."""
    if (owner := _conflict(name, spec, pools_by_key)) is not None:
        _mark_conflict(owner, body, status, patch)
        return
    spec_d = dict(spec)
    ps = pool_spec(spec_d)
    pool = PoolKeys(str(spec_d["task"]), str(spec_d["region"]))
    policy: ScalingPolicy = memo.policies.setdefault(uid, ScalingPolicy(ps))
    policy.spec = ps  # a spec edit takes effect at once; the delay clock is kept

    try:
        demand: PoolStatus = await memo.registry.status(pool)
    except (RedisError, OSError) as exc:  # scaling pauses; the next interval tries again
        if not resources.condition_is(dict(status), "RedisReachable", "False"):
            kopf.event(body, type="Warning", reason="RedisUnreachable",
                       message=f"cannot read demand from Redis ({exc}); scaling paused, "
                               f"retrying every {INTERVAL} s")
        patch.status["conditions"] = set_condition(dict(status), "RedisReachable", False, "RedisError",
                                                   str(exc)[:300], _now_iso())
        logger.warning("Redis unreachable: %s", exc)
        return
    dep = await ensure_deployment(memo.kube, name, namespace, uid, spec_d, logger,
                                  lambda: _retire_busy(memo, name, namespace, spec, logger))
    current = int(dep.get("spec", {}).get("replicas", ps.min_workers))
    decision = policy.decide(time.monotonic(), current, demand.queued, demand.workers)

    # Order matters: drain first (no new sessions land there), then make those pods the cheapest
    # to delete, and only then lower replicas, so the ReplicaSet removes exactly the idle ones.
    # Drain-if-idle is one script: a worker that took a session since `demand` was read refuses,
    # keeps its cost, and replicas drop only by the workers that did drain.
    decision = decision.after_drain(current, await memo.registry.drain_if_idle(pool, decision.drain))
    drained = set(decision.drain)
    workers_by_pod = await _pods_of(memo.redis, pool, demand, drained)
    # One list for the pool's pods, live and retired (both keep the task and region labels).
    pods = await memo.kube.list_pods(namespace, {TASK_LABEL: pool.task, REGION_LABEL: pool.region})
    retired = [p for p in pods if (p["metadata"].get("labels") or {}).get(RETIRED_LABEL) == name]
    await _remove_empty_retired(memo, retired, namespace, workers_by_pod, logger)
    for pod in [p for p in pods if (p["metadata"].get("labels") or {}).get(POOL_LABEL) == name]:
        meta = pod.get("metadata", {})
        if meta.get("deletionTimestamp"):
            continue
        used, draining = workers_by_pod.get(meta["name"], (0, False))
        marks = pod_marks_patch(meta, used, draining)  # cost, not-evictable while busy, PDB label
        if marks is not None:
            await memo.kube.patch_pod(namespace, meta["name"], marks)
    if decision.replicas != current:
        scale_to = {"spec": {"replicas": decision.replicas}}
        await memo.kube.patch_deployment(namespace, deployment_name(name), scale_to)

    if decision.changes(current):
        message = (f"{decision.reason}: {current} -> {decision.replicas} workers "
                   f"(used {demand.used}, queued {demand.queued}, buffer {ps.buffer}, "
                   f"drained {', '.join(decision.drain) or 'none'})")
        reason = "ScaleUp" if decision.reason == "scale-up" else "ScaleDown"
        kopf.event(body, type="Normal", reason=reason, message=message)
        logger.info(message)
    metrics.publish(pool.task, pool.region, decision, ps, demand.free)
    running = int((dep.get("status") or {}).get("readyReplicas") or 0)  # pods Ready (Pending GPU pods: not)
    metrics.RUNNING.labels(pool.task, pool.region).set(running)

    live = [w for w in demand.workers if w.alive and not w.draining and w.worker not in drained]
    patch.status.update(pool_status(
        decision,
        replicas=decision.replicas,
        ready=len(live),
        slots_total=sum(w.slots for w in live),
        slots_used=demand.used,
        queued=demand.queued,
        now=_now_iso(),
        old=dict(status),
        running=running,
    ))


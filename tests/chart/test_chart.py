"""The Helm chart: lint, render, validate offline, RBAC against the code, and run on the emulator."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
import urllib.error
import urllib.request
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jsonschema
import kubernetes_validate
import pytest
import redis
import yaml
from harness import Operator, eventually
from k8semu import Cluster

from cobalt_operator import rbac

ROOT = Path(__file__).resolve().parents[2]
CHART = ROOT / "charts" / "cobalt"
MULTI = Path(__file__).parent / "multi-pool.yaml"
K8S_VERSION = "1.32.0"
CUSTOM_KINDS = {"TeleopPool", "ServiceMonitor", "PodMonitor"}
MONITORING = ("--api-versions", "monitoring.coreos.com/v1/ServiceMonitor",
              "--api-versions", "monitoring.coreos.com/v1/PodMonitor")


def render(helm: str, *args: str, values: Sequence[Path] = ()) -> list[dict[str, Any]]:
    cmd = [helm, "template", "r", str(CHART), "--namespace", "default", "--include-crds", *args]
    for v in values:
        cmd += ["--values", str(v)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=True).stdout
    return [d for d in yaml.safe_load_all(out) if d]


def by_kind(docs: list[dict[str, Any]], kind: str) -> list[dict[str, Any]]:
    return [d for d in docs if d["kind"] == kind]


def crd_schema(docs: list[dict[str, Any]]) -> dict[str, Any]:
    (crd,) = by_kind(docs, "CustomResourceDefinition")
    return crd["spec"]["versions"][0]["schema"]["openAPIV3Schema"]


def test_lint_strict(helm: str) -> None:
    for values in ([], ["--values", str(MULTI)]):
        res = subprocess.run([helm, "lint", "--strict", str(CHART), *values], capture_output=True, text=True)
        assert res.returncode == 0, res.stdout + res.stderr


@pytest.mark.parametrize("values", [(), (MULTI,)], ids=["defaults", "multi-pool"])
def test_every_manifest_validates(helm: str, values: tuple[Path, ...]) -> None:
    docs = render(helm, *MONITORING, values=values)
    kinds = {d["kind"] for d in docs}
    assert {"CustomResourceDefinition", "Deployment", "StatefulSet", "Service", "Role", "RoleBinding",
            "ServiceAccount", "NetworkPolicy", "PodDisruptionBudget", "ConfigMap", "Secret", "TeleopPool",
            "ServiceMonitor", "PodMonitor", "Pod"} <= kinds
    for doc in docs:
        if doc["kind"] in CUSTOM_KINDS:
            continue
        kubernetes_validate.validate(doc, K8S_VERSION, strict=True)
    schema = crd_schema(docs)
    pools = by_kind(docs, "TeleopPool")
    assert len(pools) == (1 if not values else 3)
    for pool in pools:
        jsonschema.validate(pool, schema)
    for doc in by_kind(docs, "Deployment") + by_kind(docs, "StatefulSet") + by_kind(docs, "Pod"):
        pod = doc["spec"] if doc["kind"] == "Pod" else doc["spec"]["template"]["spec"]
        assert pod["securityContext"]["runAsNonRoot"] is True, doc["metadata"]["name"]
        for c in pod["containers"]:
            assert c["securityContext"]["allowPrivilegeEscalation"] is False
            assert c["securityContext"]["capabilities"]["drop"] == ["ALL"]
            assert c["securityContext"]["readOnlyRootFilesystem"] is True, doc["metadata"]["name"]


def test_kubernetes_validate_cli_strict(helm: str, tmp_path: Path) -> None:
    """The CLI the docs tell operators to run, on the whole multi-pool render."""
    out = tmp_path / "all.yaml"
    out.write_text(yaml.safe_dump_all(render(helm, *MONITORING, values=[MULTI])))
    cli = Path(sys.executable).parent / "kubernetes-validate"
    res = subprocess.run([str(cli), "--strict", "-k", K8S_VERSION, "--quiet", str(out)],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr


def test_multi_pool_values_reach_the_pools(helm: str) -> None:
    pools = {p["metadata"]["name"]: p["spec"] for p in by_kind(render(helm, values=[MULTI]), "TeleopPool")}
    assert set(pools) == {"lift-eu", "lift-us", "stack-eu"}
    eu = pools["lift-eu"]
    assert (eu["task"], eu["region"], eu["slotsPerWorker"], eu["minWorkers"], eu["maxWorkers"]) == (
        "lift", "eu", 8, 2, 20)
    assert eu["template"]["resources"]["limits"]["nvidia.com/gpu"] == 1
    assert eu["template"]["tolerations"][0]["key"] == "nvidia.com/gpu"
    assert pools["stack-eu"]["minWorkers"] == 0 and pools["stack-eu"]["scaleDownDelaySeconds"] == 0


def test_crd_schema_rejects_bad_pools(helm: str) -> None:
    schema = crd_schema(render(helm))
    good = {"apiVersion": "cobalt.dev/v1alpha1", "kind": "TeleopPool", "metadata": {"name": "x"},
            "spec": {"task": "lift", "region": "eu"}}
    jsonschema.validate(good, schema)
    for bad in ({"slotsPerWorker": 0}, {"minWorkers": -1}, {"task": "Bad Name"}, {"maxWorkers": "3"},
                {"scaleDownDelaySeconds": 10**6}):
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate({**good, "spec": {**good["spec"], **bad}}, schema)


def test_operator_role_grants_exactly_the_verbs_the_operator_uses(helm: str) -> None:
    operator = [d for d in render(helm) if not (d["metadata"].get("annotations") or {}).get("helm.sh/hook")]
    (role,) = by_kind(operator, "Role")
    granted: dict[tuple[str, str], set[str]] = {}
    for rule in role["rules"]:
        for group in rule["apiGroups"]:
            for res in rule["resources"]:
                granted.setdefault((group, res), set()).update(rule["verbs"])
    assert granted == {k: set(v) for k, v in rbac.RULES.items()}
    assert not by_kind(render(helm), "ClusterRole")  # namespaced only
    (binding,) = by_kind(operator, "RoleBinding")
    sa = next(d for d in by_kind(operator, "ServiceAccount") if d["metadata"]["name"].endswith("-operator"))
    assert binding["subjects"][0]["name"] == sa["metadata"]["name"]


def test_service_monitor_only_when_the_api_exists(helm: str) -> None:
    assert not by_kind(render(helm), "ServiceMonitor")
    (sm,) = by_kind(render(helm, *MONITORING), "ServiceMonitor")
    assert {e["port"] for e in sm["spec"]["endpoints"]} == {"http", "metrics"}


def test_dashboard_covers_the_metrics(helm: str) -> None:
    (cm,) = [d for d in by_kind(render(helm), "ConfigMap") if d["metadata"]["name"].endswith("-dashboard")]
    dash = json.loads(cm["data"]["cobalt.json"])
    exprs = " ".join(t["expr"] for p in dash["panels"] for t in p["targets"])
    for metric in ("cobalt_gateway_sessions", "cobalt_gateway_queue_length",
                   "cobalt_gateway_latency_seconds_bucket", "cobalt_worker_tick_seconds_bucket",
                   "cobalt_worker_slots_used", "cobalt_operator_desired_workers", "cobalt_operator_workers",
                   "cobalt_operator_scale_decisions_total"):
        assert metric in exprs, metric


def test_values_schema_rejects_unknown_keys(helm: str) -> None:
    res = subprocess.run([helm, "template", "r", str(CHART), "--set", "gateway.replicaz=2"],
                         capture_output=True, text=True)
    assert res.returncode != 0 and "replicaz" in res.stderr


def test_external_redis_and_ingress(helm: str) -> None:
    docs = render(helm, "--set", "redis.enabled=false", "--set", "redis.external.url=redis://cache:6379/1",
                  "--set", "gateway.ingress.enabled=true")
    assert not by_kind(docs, "StatefulSet")
    gw = next(d for d in by_kind(docs, "Deployment") if d["metadata"]["name"] == "r-cobalt-gateway")
    env = {e["name"]: e for e in gw["spec"]["template"]["spec"]["containers"][0]["env"]}
    assert env["COBALT_REDIS_URL"]["value"] == "redis://cache:6379/1"
    assert env["COBALT_SECRET"]["valueFrom"]["secretKeyRef"]["key"] == "secret"
    (ing,) = by_kind(docs, "Ingress")
    assert ing["metadata"]["annotations"]["nginx.ingress.kubernetes.io/proxy-read-timeout"] == "3600"
    res = subprocess.run([helm, "template", "r", str(CHART), "--set", "redis.enabled=false"],
                         capture_output=True, text=True)
    assert res.returncode != 0 and "redis.external.url is required" in res.stderr


def test_external_redis_cluster_reaches_every_service(helm: str) -> None:
    """`redis.external.cluster` turns the URL into a cluster URL (protocol.bus connects with
    redis-py's RedisCluster) for the gateway, the operator and, through it, the workers."""
    docs = render(
        helm,
        "--set",
        "redis.enabled=false",
        "--set",
        "redis.external.url=redis://:pw@rc-0.rc:6379",
        "--set",
        "redis.external.cluster=true",
    )
    assert not by_kind(docs, "StatefulSet")
    urls = {}
    for dep in by_kind(docs, "Deployment"):
        for e in dep["spec"]["template"]["spec"]["containers"][0].get("env", []):
            if e["name"] in ("COBALT_REDIS_URL", "COBALT_WORKER_REDIS_URL"):
                urls[(dep["metadata"]["name"], e["name"])] = e["value"]
    assert ("r-cobalt-gateway", "COBALT_REDIS_URL") in urls and (
        "r-cobalt-operator",
        "COBALT_REDIS_URL",
    ) in urls
    assert set(urls.values()) == {"redis+cluster://:pw@rc-0.rc:6379"}
    same = render(
        helm,
        "--set",
        "redis.enabled=false",
        "--set",
        "redis.external.url=rediss+cluster://rc:6379",
        "--set",
        "redis.external.cluster=true",
    )
    gw = next(d for d in by_kind(same, "Deployment") if d["metadata"]["name"] == "r-cobalt-gateway")
    env = {e["name"]: e.get("value") for e in gw["spec"]["template"]["spec"]["containers"][0]["env"]}
    assert env["COBALT_REDIS_URL"] == "rediss+cluster://rc:6379"


def test_worker_pdb_refuses_evicting_busy_workers_only(helm: str) -> None:
    """One PDB, over the pods the operator labels busy (cobalt_operator.resources.BUSY_LABEL), with
    maxUnavailable 0: a node drain waits for their sessions; idle workers carry no PDB."""
    from cobalt_operator.resources import BUSY_LABEL, worker_labels

    docs = render(helm)
    (pdb,) = [d for d in by_kind(docs, "PodDisruptionBudget") if "worker" in d["metadata"]["name"]]
    assert pdb["spec"]["maxUnavailable"] == 0
    selector = pdb["spec"]["selector"]["matchLabels"]
    pod_labels = worker_labels("lift-local", {"task": "lift", "region": "local"})
    assert selector == {**{k: pod_labels[k] for k in selector if k != BUSY_LABEL}, BUSY_LABEL: "true"}
    assert {k: v for k, v in selector.items() if k != BUSY_LABEL}.items() <= pod_labels.items()


def test_termination_grace_period_is_a_pool_setting(helm: str) -> None:
    sets = ["pools[0].name=p", "pools[0].task=lift", "pools[0].region=eu",
            "pools[0].terminationGracePeriodSeconds=900", "pools[0].priorityClassName=gpu"]
    docs = render(helm, *(a for kv in sets for a in ("--set", kv)))
    (pool,) = by_kind(docs, "TeleopPool")
    assert pool["spec"]["template"]["terminationGracePeriodSeconds"] == 900
    assert pool["spec"]["template"]["priorityClassName"] == "gpu"
    from cobalt_operator.resources import pod_template

    pod = pod_template("p", pool["spec"], "redis://r")
    assert (pod["spec"]["terminationGracePeriodSeconds"], pod["spec"]["priorityClassName"]) == (900, "gpu")
    (default,) = by_kind(render(helm), "TeleopPool")
    assert default["spec"]["template"]["terminationGracePeriodSeconds"] == 300


def test_uninstall_hook_deletes_the_pools_before_helm_deletes_the_role(helm: str) -> None:
    """pre-delete: a Job (cobalt_operator.uninstall) with exactly rbac.UNINSTALL_RULES; helm runs it
    before deleting anything, so the operator still releases each pool (tests/operator runs it)."""
    docs = render(helm)
    hooks = [d for d in docs if (d["metadata"].get("annotations") or {}).get("helm.sh/hook") == "pre-delete"]
    assert {d["kind"] for d in hooks} == {"ServiceAccount", "Role", "RoleBinding", "Job"}
    (job,) = by_kind(hooks, "Job")
    cmd = job["spec"]["template"]["spec"]["containers"][0]["command"]
    assert cmd[:3] == ["python", "-m", "cobalt_operator.uninstall"] and cmd[cmd.index("--release") + 1] == "r"
    (role,) = by_kind(hooks, "Role")
    granted = {(g, r): frozenset(rule["verbs"]) for rule in role["rules"]
               for g in rule["apiGroups"] for r in rule["resources"]}
    assert granted == rbac.UNINSTALL_RULES
    sa = job["spec"]["template"]["spec"]["serviceAccountName"]
    assert sa == by_kind(hooks, "ServiceAccount")[0]["metadata"]["name"]


def test_operator_built_worker_deployments_validate_against_kubernetes_schemas(helm: str) -> None:
    """What the operator sends (resources.deployment, adoption_patch's template) for every pool the
    chart renders, with the multi-pool values too, checked strictly against the 1.32 schemas; plus the
    defaults a pool that names nothing gets."""
    from cobalt_operator.resources import DEFAULT_IMAGE, deployment

    for values in ((), (MULTI,)):
        for pool in by_kind(render(helm, values=values), "TeleopPool"):
            dep = deployment(pool["metadata"]["name"], "default", "uid-1", pool["spec"], "redis://r", 1)
            kubernetes_validate.validate(dep, K8S_VERSION, strict=True)
    bare = deployment("bare", "default", "uid-2", {"task": "lift", "region": "eu"}, "redis://r", 0)
    kubernetes_validate.validate(bare, K8S_VERSION, strict=True)
    pod = bare["spec"]["template"]["spec"]
    assert pod["automountServiceAccountToken"] is False
    assert pod["containers"][0]["resources"]["requests"] and pod["containers"][0]["resources"]["limits"]
    template = crd_schema(render(helm))["properties"]["spec"]["properties"]["template"]
    crd_image = template["properties"]["image"]
    assert crd_image["default"] == DEFAULT_IMAGE and not DEFAULT_IMAGE.endswith(":latest")


def test_redis_requires_a_password_that_every_service_and_worker_uses(helm: str) -> None:
    docs = render(helm)
    (secret,) = [d for d in by_kind(docs, "Secret") if d["metadata"]["name"] == "r-cobalt-redis"]
    assert secret["data"]["password"]
    (sts,) = by_kind(docs, "StatefulSet")
    redis_c = sts["spec"]["template"]["spec"]["containers"][0]
    assert redis_c["args"][redis_c["args"].index("--requirepass") + 1] == "$(REDISCLI_AUTH)"
    ref = {"secretKeyRef": {"name": "r-cobalt-redis", "key": "password"}}
    assert {e["name"]: e.get("valueFrom") for e in redis_c["env"]}["REDISCLI_AUTH"] == ref
    envs = {}
    for dep in by_kind(docs, "Deployment"):
        container = dep["spec"]["template"]["spec"]["containers"][0]
        envs[dep["metadata"]["name"]] = {e["name"]: e for e in container["env"]}
    for name in ("r-cobalt-gateway", "r-cobalt-operator"):
        assert envs[name]["COBALT_REDIS_PASSWORD"]["valueFrom"] == ref  # from the Secret, never a literal
    # The workers: the operator builds their Deployment with the Secret the chart names.
    from cobalt_operator.resources import deployment

    secret_name = envs["r-cobalt-operator"]["COBALT_WORKER_REDIS_SECRET"]["value"]
    (pool,) = by_kind(docs, "TeleopPool")
    worker = deployment("lift-local", "default", "u", pool["spec"], "redis://r-cobalt-redis:6379/0", 1,
                        secret_name)
    env = {e["name"]: e for e in worker["spec"]["template"]["spec"]["containers"][0]["env"]}
    assert env["COBALT_REDIS_PASSWORD"]["valueFrom"] == ref
    assert all("valueFrom" in e or "pw" not in str(e.get("value")) for e in env.values())
    off = render(helm, "--set", "redis.auth.enabled=false")
    assert not [d for d in by_kind(off, "Secret") if d["metadata"]["name"] == "r-cobalt-redis"]
    off_redis = by_kind(off, "StatefulSet")[0]["spec"]["template"]["spec"]["containers"][0]
    assert "--requirepass" not in off_redis["args"]


def test_redis_accepts_only_this_releases_gateway_operator_and_workers(helm: str) -> None:
    """A pod labelled component=worker by anyone must not reach Redis: the policy also needs the
    release label, which the operator (COBALT_RELEASE) puts on its worker pods."""
    from cobalt_operator.resources import pod_template

    docs = render(helm)
    (pol,) = [d for d in by_kind(docs, "NetworkPolicy") if d["metadata"]["name"] == "r-cobalt-redis"]
    (peer,) = pol["spec"]["ingress"][0]["from"]
    selector = peer["podSelector"]

    def admitted(labels: dict[str, str]) -> bool:
        ok = all(labels.get(k) == v for k, v in selector.get("matchLabels", {}).items())
        return ok and all(labels.get(e["key"]) in e["values"] for e in selector.get("matchExpressions", []))

    (pool,) = by_kind(docs, "TeleopPool")
    def worker(release: str) -> dict[str, str]:
        return pod_template("lift-local", pool["spec"], "redis://x", release=release)["metadata"]["labels"]

    assert admitted(worker("r")) and not admitted(worker("other"))
    assert not admitted({"app.kubernetes.io/component": "worker"})
    for dep in by_kind(docs, "Deployment"):
        assert admitted(dep["spec"]["template"]["metadata"]["labels"]), dep["metadata"]["name"]


def test_gpu_values_reach_the_worker_pods(helm: str) -> None:
    """values-gpu.yaml: runtime class, priority class, GPU limit and toleration, region affinity and
    zone spread arrive in the operator-built pod spec, which validates against Kubernetes 1.32."""
    from cobalt_operator.resources import deployment

    docs = render(helm, values=(CHART / "values-gpu.yaml",))
    (pool,) = by_kind(docs, "TeleopPool")
    jsonschema.validate(pool, crd_schema(docs))
    dep = deployment("lift-eu", "default", "u", pool["spec"], "redis://r", 1)
    kubernetes_validate.validate(dep, K8S_VERSION, strict=True)
    pod = dep["spec"]["template"]["spec"]
    assert (pod["runtimeClassName"], pod["priorityClassName"]) == ("nvidia", "cobalt-workers")
    assert pod["containers"][0]["resources"]["limits"]["nvidia.com/gpu"] == 1
    required = pod["affinity"]["nodeAffinity"]["requiredDuringSchedulingIgnoredDuringExecution"]
    terms = required["nodeSelectorTerms"]
    assert terms[0]["matchExpressions"][0]["key"] == "topology.kubernetes.io/region"
    assert pod["topologySpreadConstraints"][0]["topologyKey"] == "topology.kubernetes.io/zone"
    assert pod["terminationGracePeriodSeconds"] == 900
    env = {e["name"]: e.get("value") for e in pod["containers"][0]["env"]}
    assert env["MUJOCO_GL"] == "egl" and "graphics" in env["NVIDIA_DRIVER_CAPABILITIES"].split(",")
    dockerfile = (ROOT / "docker/worker.Dockerfile").read_text()
    assert "NVIDIA_DRIVER_CAPABILITIES=graphics,compute,utility" in dockerfile
    assert "MUJOCO_GL=egl" in dockerfile


def _writable(container: dict[str, Any], pod: dict[str, Any]) -> list[str]:
    """Mount paths of the container's writable emptyDirs and volumes (not ConfigMaps or Secrets)."""
    kinds = {v["name"]: next(k for k in v if k != "name") for v in pod.get("volumes", [])}
    return [m["mountPath"] for m in container.get("volumeMounts", [])
            if not m.get("readOnly") and kinds[m["name"]] in ("emptyDir", "persistentVolumeClaim")]


def test_every_pod_runs_read_only_non_root_without_capabilities(helm: str) -> None:
    """The chart's pods and the operator-built worker pods: read-only root, non-root, no capability,
    no escalation, seccomp; what each service writes lands on an emptyDir: the worker's journals,
    tempfiles and caches, the gateway's /tmp, Redis' /data (tests/integration/test_pod_security runs
    the gateway and a recording, video-encoding worker with only those writable)."""
    from cobalt_operator.resources import deployment

    docs = render(helm, values=[MULTI])
    pods = {d["metadata"]["name"]: d["spec"]["template"]["spec"] for d in docs
            if d["kind"] in ("Deployment", "StatefulSet", "Job")}
    pods.update({d["metadata"]["name"]: d["spec"] for d in by_kind(docs, "Pod")})
    for sts in by_kind(docs, "StatefulSet"):  # a claim template is a volume of its pods
        claims = [{"name": t["metadata"]["name"], "persistentVolumeClaim": {}}
                  for t in sts["spec"].get("volumeClaimTemplates", [])]
        pod = pods[sts["metadata"]["name"]]
        pod["volumes"] = [*pod.get("volumes", []), *claims]
    for pool in by_kind(docs, "TeleopPool"):
        dep = deployment(pool["metadata"]["name"], "default", "u", pool["spec"], "redis://r", 1, release="r")
        pods[dep["metadata"]["name"]] = dep["spec"]["template"]["spec"]
    assert {"r-cobalt-gateway", "r-cobalt-redis", "r-cobalt-operator", "lift-eu-workers"} <= set(pods)
    for name, pod in pods.items():
        assert pod["securityContext"]["runAsNonRoot"] is True, name
        assert pod["securityContext"]["runAsUser"] != 0, name
        assert pod["securityContext"]["seccompProfile"] == {"type": "RuntimeDefault"}, name
        assert pod.get("automountServiceAccountToken") is False or name == "r-cobalt-operator" or (
            "uninstall" in name), name  # only the operator and its uninstall hook call the API
        for c in pod["containers"]:
            sc = c["securityContext"]
            assert (sc["readOnlyRootFilesystem"], sc["allowPrivilegeEscalation"], sc["capabilities"]) == (
                True, False, {"drop": ["ALL"]}), (name, c["name"])
    (worker,) = pods["lift-eu-workers"]["containers"]
    env = {e["name"]: e.get("value") for e in worker["env"]}
    writable = _writable(worker, pods["lift-eu-workers"])
    for var in ("COBALT_DATA_DIR", "TMPDIR", "XDG_CACHE_HOME"):  # every directory the worker writes to
        assert any(env[var] == w or env[var].startswith(w + "/") for w in writable), var
    tmp = next(v for v in pods["lift-eu-workers"]["volumes"] if v["name"] == "tmp")
    assert tmp["emptyDir"]["sizeLimit"]  # scratch is bounded; journals are not (no demo is lost to a limit)
    (gateway,) = pods["r-cobalt-gateway"]["containers"]
    assert _writable(gateway, pods["r-cobalt-gateway"]) == ["/tmp"]
    (redis_c,) = pods["r-cobalt-redis"]["containers"]
    assert _writable(redis_c, pods["r-cobalt-redis"]) == ["/data"]


def test_gateway_liveness_never_asks_redis_readiness_does(helm: str) -> None:
    """A Redis outage must make gateways unready (no new clients), never restart them (every
    WebSocket would drop): liveness is /livez, readiness /healthz (tests/integration/test_faults)."""
    gw = next(d for d in by_kind(render(helm), "Deployment") if d["metadata"]["name"] == "r-cobalt-gateway")
    container = gw["spec"]["template"]["spec"]["containers"][0]
    assert container["livenessProbe"]["httpGet"]["path"] == "/livez"
    assert container["readinessProbe"]["httpGet"]["path"] == "/healthz"


def test_worker_pods_probe_the_worker_health_endpoints(helm: str) -> None:
    """Every operator-built worker pod (chart pools, multi-pool values) probes the endpoints the worker
    serves on its metrics port (tests/integration/test_worker_probes): liveness and the startup probe
    on /livez (never Redis), readiness on /readyz; the named port is the one the worker listens on."""
    from cobalt_operator.resources import WORKER_METRICS_PORT, deployment
    from protocol.local import free_port
    from worker import health_server
    from worker.health import HealthState

    port = free_port()
    server = health_server.serve(port, HealthState(), addr="127.0.0.1")  # a worker not yet started
    try:
        for path, want in (("/livez", "starting"), ("/readyz", "not registered")):
            with pytest.raises(urllib.error.HTTPError) as err:
                urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=5)
            assert err.value.code == 503 and want in err.value.read().decode()
    finally:
        server.shutdown()

    for values in ((), (MULTI,)):
        for pool in by_kind(render(helm, values=values), "TeleopPool"):
            dep = deployment(pool["metadata"]["name"], "default", "uid-1", pool["spec"], "redis://r", 1)
            (c,) = dep["spec"]["template"]["spec"]["containers"]
            ports = {p["name"]: p["containerPort"] for p in c["ports"]}
            env = {e["name"]: e.get("value") for e in c["env"]}
            assert int(env["COBALT_METRICS_PORT"]) == ports["metrics"] == WORKER_METRICS_PORT
            for probe, path in (("startupProbe", "/livez"), ("livenessProbe", "/livez"),
                                ("readinessProbe", "/readyz")):
                assert c[probe]["httpGet"] == {"path": path, "port": "metrics"}, probe
            # the start (model compile, GL, first registration) gets far longer than a hung tick
            start = c["startupProbe"]["periodSeconds"] * c["startupProbe"]["failureThreshold"]
            hung = c["livenessProbe"]["periodSeconds"] * c["livenessProbe"]["failureThreshold"]
            assert start >= 300 and hung <= 60


def _path(cluster: Cluster, doc: dict[str, Any]) -> str:
    """The collection URL of a manifest, from the emulator's discovery data (kind -> plural)."""
    assert cluster.emu is not None
    group, _, version = doc["apiVersion"].rpartition("/")
    for res in cluster.emu.resources:
        info = cluster.emu.resources[res]
        same = res.group == group and res.version == version and info.kind == doc["kind"]
        if same and "/" not in res.plural:
            base = f"/apis/{group}/{version}" if group else f"/api/{version}"
            return f"{base}/namespaces/default/{res.plural}" if info.namespaced else f"{base}/{res.plural}"
    raise AssertionError(f"no resource for {doc['apiVersion']} {doc['kind']}")


def test_rendered_chart_on_the_emulator_with_the_operator(
    helm: str, redis_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    docs = render(helm, "--skip-tests", values=[MULTI])
    crds = by_kind(docs, "CustomResourceDefinition")
    with Cluster(crds) as cluster:
        for doc in docs:
            cluster.api("POST", _path(cluster, doc), doc)
        monkeypatch.setenv("KUBECONFIG", str(cluster.kubeconfig(tmp_path / "kubeconfig")))
        monkeypatch.setenv("COBALT_REDIS_URL", redis_url)
        monkeypatch.delenv("KUBERNETES_SERVICE_HOST", raising=False)
        redis.Redis.from_url(redis_url).ping()
        with Operator(["default"]):
            want = {"lift-eu-workers": 2, "lift-us-workers": 1, "stack-eu-workers": 0}

            def deployments() -> dict[str, int]:
                deps = cluster.items("apps/v1/deployments")
                return {d["metadata"]["name"]: d["spec"]["replicas"]
                        for d in deps if d["metadata"]["name"].endswith("-workers")}

            eventually(lambda: deployments() == want, timeout=10)
            eu = cluster.get("apps/v1/deployments", "default", "lift-eu-workers")
            assert eu is not None
            pod = eu["spec"]["template"]["spec"]
            assert pod["containers"][0]["resources"]["limits"]["nvidia.com/gpu"] == 1
            assert pod["nodeSelector"] == {"nvidia.com/gpu.present": "true"}
            env = {e["name"]: e.get("value") for e in pod["containers"][0]["env"]}
            assert env["MUJOCO_GL"] == "egl" and env["COBALT_SLOTS"] == "8"
            # The chart's own Deployments are all there too (nothing runs them: the emulator has no kubelet).
            names = {d["metadata"]["name"] for d in cluster.items("apps/v1/deployments")}
            assert {"r-cobalt-gateway", "r-cobalt-operator"} <= names


def test_gating_policy_reaches_the_gateway_as_a_mounted_file(helm: str, tmp_path: Path) -> None:
    values = tmp_path / "gating.yaml"
    values.write_text(
        'gateway:\n  gating: |\n    [tasks.lift]\n    requires = [{ task = "eval_pose", min_score = 60 }]\n'
    )
    docs = render(helm, values=(values,))
    from gateway.gating import parse_policy

    (cm,) = [d for d in by_kind(docs, "ConfigMap") if d["metadata"]["name"] == "r-cobalt-gateway-gating"]


    assert parse_policy(tomllib.loads(cm["data"]["gating.toml"])).requirements("lift")[0].min_score == 60
    gw = next(d for d in by_kind(docs, "Deployment") if d["metadata"]["name"] == "r-cobalt-gateway")
    pod = gw["spec"]["template"]["spec"]
    env = {e["name"]: e.get("value") for e in pod["containers"][0]["env"]}
    (mount,) = [m for m in pod["containers"][0]["volumeMounts"] if m["name"] == "gating"]
    assert env["COBALT_GATING_FILE"] == f"{mount['mountPath']}/gating.toml"
    (volume,) = [v for v in pod["volumes"] if v["name"] == "gating"]
    assert volume["configMap"]["name"] == cm["metadata"]["name"]
    for doc in (cm, gw):
        kubernetes_validate.validate(doc, K8S_VERSION, strict=True)
    plain = render(helm)  # no policy: nothing gated, nothing mounted
    gw = next(d for d in by_kind(plain, "Deployment") if d["metadata"]["name"] == "r-cobalt-gateway")
    names = {e["name"] for e in gw["spec"]["template"]["spec"]["containers"][0]["env"]}
    assert "COBALT_GATING_FILE" not in names


def test_a_study_reaches_the_gateway_as_a_mounted_file_beside_the_gating_policy(
    helm: str, tmp_path: Path
) -> None:
    example = (Path(__file__).parents[2] / "docs" / "examples" / "study.toml").read_text()
    values = tmp_path / "study.yaml"
    values.write_text(
        yaml.safe_dump({"gateway": {"study": example, "gating": "[tasks.lift]\nrequires = []\n"}})
    )
    docs = render(helm, values=(values,))
    from protocol.study import parse_study

    (cm,) = [d for d in by_kind(docs, "ConfigMap") if d["metadata"]["name"] == "r-cobalt-gateway-study"]
    assert parse_study(tomllib.loads(cm["data"]["study.toml"])).name == "curriculum-pilot"
    gw = next(d for d in by_kind(docs, "Deployment") if d["metadata"]["name"] == "r-cobalt-gateway")
    pod = gw["spec"]["template"]["spec"]
    env = {e["name"]: e.get("value") for e in pod["containers"][0]["env"]}
    mounts = {m["name"]: m["mountPath"] for m in pod["containers"][0]["volumeMounts"]}
    assert env["COBALT_STUDY_FILE"] == f"{mounts['study']}/study.toml" and "gating" in mounts
    vols = {v["name"]: v["configMap"]["name"] for v in pod["volumes"] if "configMap" in v}
    assert vols == {"gating": "r-cobalt-gateway-gating", "study": "r-cobalt-gateway-study"}
    for doc in (cm, gw):
        kubernetes_validate.validate(doc, K8S_VERSION, strict=True)

"""The chart's NetworkPolicies, rendered by the real helm and evaluated with NetworkPolicy semantics
(tests/chart/netpol.py stands in for the CNI that enforces them in a cluster): every pod works under
default-deny in both directions, and nothing else gets through."""

from __future__ import annotations

from typing import Any

import kubernetes_validate
import pytest

from cobalt_operator.resources import pod_template
from tests.chart.netpol import External, Pod, allowed, selects
from tests.chart.test_chart import K8S_VERSION, by_kind, render

DNS = Pod({"k8s-app": "kube-dns"}, namespace="kube-system")
PROMETHEUS = Pod({"app": "prometheus"}, namespace="monitoring")
BROWSER = External("198.51.100.20")
S3 = External("52.216.0.10")
API = External("10.96.0.1")


def _pods(docs: list[dict[str, Any]], release: str = "r") -> dict[str, Pod]:
    """The release's pods by component, labelled as the chart (and the operator, for workers) labels them."""
    pods = {}
    for d in docs:
        if d["kind"] in ("Deployment", "StatefulSet", "Job"):
            labels = d["spec"]["template"]["metadata"]["labels"]
            pods[labels["app.kubernetes.io/component"]] = Pod(labels)
        if d["kind"] == "Pod" and d["metadata"].get("annotations", {}).get("helm.sh/hook") == "test":
            pods["helm-test"] = Pod(d["metadata"]["labels"])
    (pool,) = by_kind(docs, "TeleopPool")[:1]
    pods["worker"] = Pod(pod_template("p", pool["spec"], "redis://x", release=release)["metadata"]["labels"])
    return pods


def _policies(*args: str) -> tuple[list[dict[str, Any]], dict[str, Pod]]:
    docs = render(HELM, *args)
    policies = by_kind(docs, "NetworkPolicy")
    for pol in policies:
        kubernetes_validate.validate(pol, K8S_VERSION, strict=True)
        pol["metadata"].setdefault("namespace", "default")
    return policies, _pods(docs)


HELM = ""


@pytest.fixture(autouse=True)
def _helm(helm: str) -> None:
    global HELM
    HELM = helm


def test_every_pod_of_the_release_is_isolated_both_ways() -> None:
    docs = render(
        HELM,
        "--set",
        "turn.enabled=true",
        "--set",
        "turn.host=t.example.com",
        "--set",
        "storage.url=s3://b/p",
    )
    policies = by_kind(docs, "NetworkPolicy")
    pods = _pods(docs)

    for component in ("gateway", "operator", "worker", "redis", "turn", "uninstall", "helm-test"):
        types = set()
        for pol in policies:
            if selects(pol["spec"]["podSelector"], pods[component].labels):
                types |= set(pol["spec"]["policyTypes"])
        assert types == {"Ingress", "Egress"}, component


def test_redis_is_reached_only_by_this_releases_services_and_reaches_nothing() -> None:
    policies, pods = _policies()
    for component in ("gateway", "operator", "worker", "helm-test"):
        assert allowed(policies, pods[component], pods["redis"], 6379), component
    other_release = Pod({**pods["worker"].labels, "app.kubernetes.io/instance": "other"})
    assert not allowed(policies, other_release, pods["redis"], 6379)
    assert not allowed(policies, Pod({"app.kubernetes.io/component": "worker"}), pods["redis"], 6379)
    assert not allowed(policies, pods["gateway"], pods["redis"], 6380)
    assert not allowed(policies, pods["redis"], BROWSER, 443)
    assert not allowed(policies, pods["redis"], DNS, 53, "UDP")


def test_dns_is_reachable_from_every_service_and_only_cluster_dns() -> None:
    policies, pods = _policies()
    for component in ("gateway", "operator", "worker"):
        assert allowed(policies, pods[component], DNS, 53, "UDP"), component
        assert allowed(policies, pods[component], DNS, 53, "TCP"), component
        assert not allowed(policies, pods[component], Pod({"k8s-app": "kube-dns"}), 53, "UDP"), component


def test_operator_reaches_the_api_server_and_workers_do_not() -> None:
    policies, pods = _policies()
    assert allowed(policies, pods["operator"], API, 443) and allowed(policies, pods["operator"], API, 6443)
    assert not allowed(policies, pods["worker"], API, 443)
    assert not allowed(policies, pods["gateway"], API, 443)
    pinned, pods = _policies("--set", "networkPolicy.apiServer.cidrs={10.96.0.1/32}")
    assert allowed(pinned, pods["operator"], API, 443)
    assert not allowed(pinned, pods["operator"], External("10.96.0.2"), 443)


def test_workers_reach_object_storage_only_when_one_is_configured() -> None:
    policies, pods = _policies()
    assert not allowed(policies, pods["worker"], S3, 443)  # no storage.url: nothing to reach
    policies, pods = _policies("--set", "storage.url=s3://demos/run")
    assert allowed(policies, pods["worker"], S3, 443)
    assert not allowed(policies, pods["worker"], S3, 80)
    pinned, pods = _policies(
        "--set",
        "storage.url=s3://demos/run",
        "--set",
        "networkPolicy.storage.cidrs={52.216.0.0/15}",
        "--set",
        "networkPolicy.storage.ports={443,9000}",
    )
    assert allowed(pinned, pods["worker"], S3, 9000)
    assert not allowed(pinned, pods["worker"], External("8.8.8.8"), 443)


def test_workers_serve_metrics_and_probes_only_and_never_talk_to_the_gateway() -> None:
    policies, pods = _policies()
    assert allowed(policies, PROMETHEUS, pods["worker"], 9100)
    assert not allowed(policies, PROMETHEUS, pods["worker"], 22)
    assert not allowed(policies, pods["worker"], pods["gateway"], 8765)
    assert not allowed(policies, pods["gateway"], pods["worker"], 9100)


def test_gateway_takes_clients_and_media_and_redis_egress_follows_an_external_redis() -> None:
    policies, pods = _policies()
    assert allowed(policies, BROWSER, pods["gateway"], 8765)
    assert allowed(policies, BROWSER, pods["gateway"], 50_000, "UDP")  # direct WebRTC by default
    assert allowed(policies, pods["gateway"], BROWSER, 50_000, "UDP")
    assert not allowed(policies, BROWSER, pods["gateway"], 9999)
    external, pods = _policies(
        "--set",
        "redis.enabled=false",
        "--set",
        "redis.external.url=redis://10.0.0.5:6379",
        "--set",
        "networkPolicy.externalRedis.cidrs={10.0.0.0/24}",
    )
    assert allowed(external, pods["gateway"], External("10.0.0.5"), 6379)
    assert allowed(external, pods["worker"], External("10.0.0.6"), 6379)
    assert not allowed(external, pods["gateway"], External("10.1.0.5"), 6379)
    assert "redis" not in pods


def test_turn_only_media_reaches_gateways_through_the_turn_server() -> None:
    policies, pods = _policies(
        "--set",
        "turn.enabled=true",
        "--set",
        "turn.host=t.example.com",
        "--set",
        "networkPolicy.media.cidrs=null",
    )
    turn, gw = pods["turn"], pods["gateway"]
    assert not allowed(policies, BROWSER, gw, 50_000, "UDP")  # no direct media path
    assert allowed(policies, BROWSER, turn, 3478, "UDP") and allowed(policies, BROWSER, turn, 3478, "TCP")
    assert allowed(policies, BROWSER, turn, 49160, "UDP") and allowed(policies, BROWSER, turn, 49179, "UDP")
    assert not allowed(policies, BROWSER, turn, 49180, "UDP")
    assert allowed(policies, turn, gw, 50_000, "UDP") and allowed(policies, gw, turn, 49170, "UDP")
    assert allowed(policies, gw, turn, 3478, "TCP")
    for target, port in ((pods["redis"], 6379), (pods["worker"], 9100), (pods["operator"], 8080), (API, 443)):
        assert not allowed(policies, turn, target, port, "UDP") and not allowed(policies, turn, target, port)
    assert allowed(policies, BROWSER, gw, 8765)  # the page and WebSocket still reach the gateway


def test_hook_and_test_pods_work_under_default_deny() -> None:
    """The uninstall Job reaches the API server (it deletes the pools); `helm test` pods reach Redis
    and the gateway; neither reaches anything else."""
    policies, pods = _policies()
    hook, probe = pods["uninstall"], pods["helm-test"]
    assert allowed(policies, hook, API, 443) and allowed(policies, hook, DNS, 53, "UDP")
    assert not allowed(policies, hook, pods["redis"], 6379)
    assert allowed(policies, probe, pods["redis"], 6379) and allowed(policies, probe, pods["gateway"], 8765)
    assert allowed(policies, probe, DNS, 53, "UDP")
    assert not allowed(policies, probe, API, 443) and not allowed(policies, probe, BROWSER, 443)
    assert not allowed(policies, PROMETHEUS, probe, 8080)

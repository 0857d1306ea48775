"""NetworkPolicy semantics (networking.k8s.io/v1), evaluated over rendered manifests.

No CNI runs here, so this stands in for the one that would enforce the chart's policies: it
implements the documented rules (kubernetes.io/docs/concepts/services-networking/network-policies):
a pod selected by any policy with a policy type is isolated in that direction, and a connection
is allowed only if both the source's egress and the destination's ingress allow it; rules are
unions; an absent `from`/`to` or `ports` matches everything; a `podSelector` peer alone means the
policy's namespace, with a `namespaceSelector` the namespaces it selects; `ipBlock` matches
addresses outside the cluster's pods; a port without a number means every port of its protocol,
`endPort` a range. Named ports are not supported (the chart uses numbers).
"""

from __future__ import annotations

import ipaddress
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Pod:
    labels: Mapping[str, str]
    namespace: str = "default"
    namespace_labels: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        ns = {"kubernetes.io/metadata.name": self.namespace, **self.namespace_labels}
        object.__setattr__(self, "namespace_labels", ns)


@dataclass(frozen=True)
class External:
    """An address outside the cluster's pod network (a browser, an S3 endpoint, the API server)."""

    ip: str


Endpoint = Pod | External


def selects(selector: Mapping[str, Any], labels: Mapping[str, str]) -> bool:
    if any(labels.get(k) != v for k, v in (selector.get("matchLabels") or {}).items()):
        return False
    for expr in selector.get("matchExpressions") or []:
        key, op, values = expr["key"], expr["operator"], expr.get("values") or []
        ok = {
            "In": labels.get(key) in values,
            "NotIn": labels.get(key) not in values,
            "Exists": key in labels,
            "DoesNotExist": key not in labels,
        }[op]
        if not ok:
            return False
    return True


def _peer_matches(peer: Mapping[str, Any], policy_ns: str, ep: Endpoint) -> bool:
    if "ipBlock" in peer:
        if not isinstance(ep, External):
            return False
        addr = ipaddress.ip_address(ep.ip)
        block = peer["ipBlock"]
        inside = addr in ipaddress.ip_network(block["cidr"])
        return inside and not any(addr in ipaddress.ip_network(e) for e in block.get("except") or [])
    if not isinstance(ep, Pod):
        return False
    if "namespaceSelector" in peer:
        if not selects(peer["namespaceSelector"], ep.namespace_labels):
            return False
    elif ep.namespace != policy_ns:
        return False
    return selects(peer.get("podSelector") or {}, ep.labels)


def _port_matches(ports: Iterable[Mapping[str, Any]] | None, port: int, protocol: str) -> bool:
    if not ports:
        return True
    for p in ports:
        if p.get("protocol", "TCP") != protocol:
            continue
        if "port" not in p:
            return True
        if not isinstance(p["port"], int):
            raise ValueError(f"named port {p['port']!r}: not supported here")
        if p["port"] <= port <= p.get("endPort", p["port"]):
            return True
    return False


def _direction(
    policies: Iterable[Mapping[str, Any]], pod: Pod, peer: Endpoint, port: int, protocol: str, kind: str
) -> bool:
    key, peers_key = ("ingress", "from") if kind == "Ingress" else ("egress", "to")
    isolating = [
        p
        for p in policies
        if p["metadata"].get("namespace", "default") == pod.namespace
        and selects(p["spec"]["podSelector"], pod.labels)
        and kind in p["spec"].get("policyTypes", ["Ingress"])
    ]
    if not isolating:
        return True
    for pol in isolating:
        ns = pol["metadata"].get("namespace", "default")
        for rule in pol["spec"].get(key) or []:
            peers = rule.get(peers_key)
            if peers is not None and not any(_peer_matches(pr, ns, peer) for pr in peers):
                continue
            if _port_matches(rule.get("ports"), port, protocol):
                return True
    return False


def allowed(
    policies: Iterable[Mapping[str, Any]], src: Endpoint, dst: Endpoint, port: int, protocol: str = "TCP"
) -> bool:
    """Whether a connection from `src` to `dst`'s `port` is allowed by every policy that applies."""
    policies = list(policies)
    out = not isinstance(src, Pod) or _direction(policies, src, dst, port, protocol, "Egress")
    into = not isinstance(dst, Pod) or _direction(policies, dst, src, port, protocol, "Ingress")
    return out and into

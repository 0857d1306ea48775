"""turn.enabled: the chart's coturn (Deployment, Service with its UDP relay ports, Secret) and the
gateway's TURN settings, which must name the same secret and address (tests/browser/test_turn.py runs
the rendered coturn arguments with Debian's turnserver)."""

from __future__ import annotations

import json
import subprocess

import kubernetes_validate

from tests.chart.test_chart import CHART, K8S_VERSION, by_kind, render

TURN = (
    "--set",
    "turn.enabled=true",
    "--set",
    "turn.host=turn.example.com",
    "--set",
    "turn.externalIP=203.0.113.7",
)


def test_turn_renders_coturn_and_the_gateway_uses_it(helm: str) -> None:
    docs = render(helm, *TURN, "--set", "gateway.iceServers[0].urls=stun:stun.example.com:3478")
    for doc in docs:
        if doc["kind"] not in ("CustomResourceDefinition", "TeleopPool"):
            kubernetes_validate.validate(doc, K8S_VERSION, strict=True)
    deps = {d["metadata"]["name"]: d for d in by_kind(docs, "Deployment")}
    (turn,) = deps["r-cobalt-turn"]["spec"]["template"]["spec"]["containers"]
    assert deps["r-cobalt-turn"]["spec"]["replicas"] == 1  # allocation and relay on one process
    assert "--use-auth-secret" in turn["args"] and "--static-auth-secret=$(TURN_SECRET)" in turn["args"]
    assert "--external-ip=203.0.113.7/$(POD_IP)" in turn["args"]
    assert {"--min-port=49160", "--max-port=49179", "--listening-port=3478"} <= set(turn["args"])
    turn_secret = next(e for e in turn["env"] if e["name"] == "TURN_SECRET")["valueFrom"]["secretKeyRef"]

    (svc,) = [s for s in by_kind(docs, "Service") if s["metadata"]["name"] == "r-cobalt-turn"]
    assert svc["spec"]["type"] == "LoadBalancer" and svc["spec"]["externalTrafficPolicy"] == "Local"
    relay = sorted(p["port"] for p in svc["spec"]["ports"] if p["name"].startswith("relay-"))
    assert relay == list(range(49160, 49180)) and all(
        p["protocol"] == "UDP" for p in svc["spec"]["ports"] if p["name"].startswith("relay-")
    )
    assert {(p["port"], p["protocol"]) for p in svc["spec"]["ports"]} >= {(3478, "UDP"), (3478, "TCP")}
    (secret,) = [s for s in by_kind(docs, "Secret") if s["metadata"]["name"] == turn_secret["name"]]
    assert secret["metadata"]["annotations"]["helm.sh/resource-policy"] == "keep"

    (gw,) = deps["r-cobalt-gateway"]["spec"]["template"]["spec"]["containers"]
    env = {e["name"]: e for e in gw["env"]}
    assert env["COBALT_TURN_URLS"]["value"] == (
        "turn:turn.example.com:3478?transport=udp,turn:turn.example.com:3478?transport=tcp"
    )
    assert env["COBALT_TURN_SECRET"]["valueFrom"]["secretKeyRef"] == turn_secret
    assert json.loads(env["COBALT_ICE_SERVERS"]["value"]) == [{"urls": "stun:stun.example.com:3478"}]
    assert env["COBALT_TURN_TTL_S"]["value"] == "3600"


def test_turn_off_by_default_and_bad_turn_values_fail_the_install(helm: str) -> None:
    docs = render(helm)
    assert not [d for d in docs if d["metadata"]["name"].endswith("-turn")]
    (gw,) = [d for d in by_kind(docs, "Deployment") if d["metadata"]["name"] == "r-cobalt-gateway"]
    env = {e["name"]: e.get("value") for e in gw["spec"]["template"]["spec"]["containers"][0]["env"]}
    assert env["COBALT_ICE_SERVERS"] == "[]" and "COBALT_TURN_URLS" not in env
    for args, why in (
        (("--set", "turn.enabled=true"), "turn.host is required"),
        ((*TURN, "--set", "turn.relayPortMin=50000", "--set", "turn.relayPortMax=49999"), "must not exceed"),
        ((*TURN, "--set", "turn.credentialTTLSeconds=5"), "credentialTTLSeconds"),
    ):
        res = subprocess.run([helm, "template", "r", str(CHART), *args], capture_output=True, text=True)
        assert res.returncode != 0 and why in res.stderr, res.stderr

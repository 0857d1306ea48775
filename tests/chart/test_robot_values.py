"""robots[]: a robot station renders as one robot-worker pod pinned to the node wired to its arm."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

CHART = Path(__file__).resolve().parents[2] / "charts" / "cobalt"
LAB1 = {
    "name": "lab1",
    "station": "franka-lab1",
    "robotHost": "172.16.0.2",
    "node": "robot-ws-1",
    "hostCIDR": "10.0.3.7/32",
    "camera": "/dev/video0",
    "supplementalGroups": [44],
    "realtime": True,
    "dataHostPath": "/var/lib/cobalt-robot",
    "limits": {"workspace_min": [0.35, -0.25, 0.12], "workspace_max": [0.65, 0.25, 0.5]},
}


def render(
    helm: str, tmp_path: Path, robots: list[dict[str, Any]], **more: Any
) -> subprocess.CompletedProcess[str]:
    values = tmp_path / "robots.yaml"
    values.write_text(yaml.safe_dump({"robots": robots, **more}))
    cmd = [helm, "template", "r", str(CHART), "--namespace", "default", "-f", str(values)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60)


def docs(helm: str, tmp_path: Path, robots: list[dict[str, Any]], **more: Any) -> list[dict[str, Any]]:
    out = render(helm, tmp_path, robots, **more)
    assert out.returncode == 0, out.stderr
    return [d for d in yaml.safe_load_all(out.stdout) if d]


def robot_deployments(found: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [
        d
        for d in found
        if d["kind"] == "Deployment" and d["metadata"]["labels"].get("app.kubernetes.io/component") == "robot"
    ]


def test_a_robot_station_is_one_worker_on_the_arms_node(helm: str, tmp_path: Path) -> None:
    (dep,) = robot_deployments(docs(helm, tmp_path, [LAB1]))
    assert (
        dep["spec"]["replicas"] == 1 and dep["spec"]["strategy"]["type"] == "Recreate"
    )  # one arm, one worker
    pod = dep["spec"]["template"]["spec"]
    assert pod["hostNetwork"] is True and pod["dnsPolicy"] == "ClusterFirstWithHostNet"
    assert pod["nodeSelector"] == {"kubernetes.io/hostname": "robot-ws-1"}
    assert pod["automountServiceAccountToken"] is False and pod["securityContext"]["runAsNonRoot"] is True
    assert pod["securityContext"]["supplementalGroups"] == [44]
    (c,) = pod["containers"]
    assert c["command"] == ["python", "-m", "worker.robot"]
    for arg in ("--station=franka-lab1", "--robot-host=172.16.0.2", "--camera=/dev/video0", "--realtime"):
        assert arg in c["args"], arg
    env = {e["name"]: e.get("value", e.get("valueFrom")) for e in c["env"]}
    assert env["COBALT_REDIS_URL"] == "redis://r-cobalt-redis:6379/0" and "COBALT_REDIS_PASSWORD" in env
    assert json.loads(env["COBALT_ROBOT_LIMITS"]) == LAB1["limits"]
    sc = c["securityContext"]
    assert sc["readOnlyRootFilesystem"] and sc["capabilities"] == {"drop": ["ALL"], "add": ["SYS_NICE"]}
    volumes = {v["name"]: v for v in pod["volumes"]}
    assert volumes["camera"]["hostPath"] == {"path": "/dev/video0", "type": "CharDevice"}
    assert volumes["data"]["hostPath"]["path"] == "/var/lib/cobalt-robot"


def test_a_minimal_station_asks_for_nothing_it_does_not_need(helm: str, tmp_path: Path) -> None:
    minimal = {k: LAB1[k] for k in ("name", "station", "robotHost", "node")}
    deps = robot_deployments(docs(helm, tmp_path, [minimal, {**minimal, "name": "lab2", "station": "b"}]))
    assert len({d["metadata"]["name"] for d in deps}) == 2  # one pod per station
    dep = deps[0]
    pod = dep["spec"]["template"]["spec"]
    (c,) = pod["containers"]
    assert "--camera=off" in c["args"] and "--realtime" not in c["args"]
    assert "add" not in c["securityContext"]["capabilities"]
    volumes = {v["name"]: v for v in pod["volumes"]}
    assert set(volumes) == {"tmp", "data"} and "emptyDir" in volumes["data"]  # no host path, no device


def storage_of(pod: dict[str, Any]) -> dict[str, Any]:
    """What decides where a worker pod's demos go: the storage env, the secret, the identity, the store."""
    (c,) = pod["containers"]
    env = {e["name"]: e.get("value") for e in c["env"]}
    stores = {m["mountPath"]: v for m in c["volumeMounts"] for v in pod["volumes"] if v["name"] == m["name"]}
    return {
        "url": env.get("COBALT_STORAGE_URL"),
        "envFrom": c.get("envFrom"),
        "serviceAccountName": pod.get("serviceAccountName"),
        "store": stores.get("/var/lib/cobalt/store"),
    }


@pytest.mark.parametrize(
    "storage",
    [
        {"url": "s3://demos/cobalt", "credentialsSecret": "s3-creds", "serviceAccountName": "uploader"},
        {"pvc": "cobalt-demos"},
        {},
    ],
    ids=["s3", "pvc", "none"],
)
def test_a_station_stores_its_demos_where_the_pools_workers_do(
    helm: str, tmp_path: Path, storage: dict[str, str]
) -> None:
    """The chart's storage values reach the robot pod as the operator gives them to a pool's workers."""
    from cobalt_operator.resources import pod_template

    found = docs(helm, tmp_path, [LAB1], storage=storage)
    (dep,) = robot_deployments(found)
    robot = storage_of(dep["spec"]["template"]["spec"])
    pool = next(d for d in found if d["kind"] == "TeleopPool")
    sim = storage_of(pod_template("p", pool["spec"], "redis://r")["spec"])
    assert robot == sim
    if storage.get("url"):
        assert robot["url"] == "s3://demos/cobalt"
        assert robot["envFrom"] == [{"secretRef": {"name": "s3-creds"}}]
    elif storage.get("pvc"):
        assert robot["url"] == "file:///var/lib/cobalt/store"
        assert robot["store"]["persistentVolumeClaim"] == {"claimName": "cobalt-demos"}
    else:
        assert robot == {"url": None, "envFrom": None, "serviceAccountName": None, "store": None}


def test_redis_admits_the_robots_node_under_its_network_policy(helm: str, tmp_path: Path) -> None:
    (policy,) = [
        d
        for d in docs(helm, tmp_path, [LAB1])
        if d["kind"] == "NetworkPolicy" and d["metadata"]["name"] == "r-cobalt-redis"
    ]
    peers = [p for rule in policy["spec"]["ingress"] for p in rule["from"]]
    assert {"ipBlock": {"cidr": "10.0.3.7/32"}} in peers
    (without,) = [
        d
        for d in docs(helm, tmp_path, [])
        if d["kind"] == "NetworkPolicy" and d["metadata"]["name"] == "r-cobalt-redis"
    ]
    assert not any("ipBlock" in p for rule in without["spec"]["ingress"] for p in rule["from"])
    assert not robot_deployments(docs(helm, tmp_path, []))


def test_a_station_without_its_arm_or_node_or_with_a_bad_camera_is_refused(helm: str, tmp_path: Path) -> None:
    for missing in ("robotHost", "node"):
        out = render(helm, tmp_path, [{k: v for k, v in LAB1.items() if k != missing}])
        assert out.returncode != 0 and missing in out.stderr, out.stderr
    out = render(helm, tmp_path, [{**LAB1, "camera": "rtsp://cam"}])
    assert out.returncode != 0 and "camera" in out.stderr

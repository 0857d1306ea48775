"""storage.* values reach the worker pods: the URL, the credentials Secret, a PVC, the journal volume."""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

import jsonschema
import yaml

from cobalt_operator.resources import JOURNAL_DIR, STORE_DIR, pod_template

CHART = Path(__file__).resolve().parents[2] / "charts" / "cobalt"


def pools(helm: str, *sets: str) -> list[dict[str, Any]]:
    cmd = [helm, "template", "r", str(CHART), "--namespace", "default", "--include-crds"]
    for s in sets:
        cmd += ["--set", s]
    docs = [d for d in yaml.safe_load_all(subprocess.run(cmd, capture_output=True, text=True, timeout=60,
                                                         check=True).stdout) if d]
    crd = next(d for d in docs if d["kind"] == "CustomResourceDefinition")
    schema = crd["spec"]["versions"][0]["schema"]["openAPIV3Schema"]
    found = [d for d in docs if d["kind"] == "TeleopPool"]
    for p in found:
        jsonschema.validate(p, schema)  # the CRD accepts what the chart renders
    return found


def env_of(container: dict[str, Any]) -> dict[str, Any]:
    return {e["name"]: e.get("value", e.get("valueFrom")) for e in container["env"]}


def test_object_store_url_and_secret_reach_the_worker_container(helm: str) -> None:
    (pool,) = pools(helm, "storage.url=s3://demos/run1", "storage.credentialsSecret=s3-creds",
                    "storage.serviceAccountName=cobalt-writer")
    assert pool["spec"]["template"]["storage"] == {"url": "s3://demos/run1", "credentialsSecret": "s3-creds"}
    assert pool["spec"]["template"]["serviceAccountName"] == "cobalt-writer"
    pod = pod_template(pool["metadata"]["name"], pool["spec"], "redis://r:6379/0")["spec"]
    (c,) = pod["containers"]
    env = env_of(c)
    assert env["COBALT_STORAGE_URL"] == "s3://demos/run1" and env["COBALT_DATA_DIR"] == JOURNAL_DIR
    assert c["envFrom"] == [{"secretRef": {"name": "s3-creds"}}]
    assert {"name": "journal", "emptyDir": {}} in pod["volumes"]  # journals outlive a crashed container
    assert pod["serviceAccountName"] == "cobalt-writer"


def test_pvc_becomes_a_file_store(helm: str) -> None:
    (pool,) = pools(helm, "storage.pvc=demos-rwx")
    pod = pod_template(pool["metadata"]["name"], pool["spec"], "redis://r:6379/0")["spec"]
    (c,) = pod["containers"]
    assert env_of(c)["COBALT_STORAGE_URL"] == f"file://{STORE_DIR}"
    assert {"name": "store", "persistentVolumeClaim": {"claimName": "demos-rwx"}} in pod["volumes"]
    assert {"name": "store", "mountPath": STORE_DIR} in c["volumeMounts"]


def test_no_storage_keeps_the_pods_disk(helm: str) -> None:
    (pool,) = pools(helm)
    assert "storage" not in pool["spec"]["template"]
    (c,) = pod_template(pool["metadata"]["name"], pool["spec"], "redis://r:6379/0")["spec"]["containers"]
    assert "COBALT_STORAGE_URL" not in env_of(c) and "envFrom" not in c

"""Operator test fixtures: the emulated API server and kopf running the real handlers in a thread."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

# Read at import by cobalt_operator.handlers (kopf fixes a timer's interval when it is declared).
os.environ.setdefault("COBALT_OPERATOR_INTERVAL", "0.4")
os.environ.setdefault("COBALT_OPERATOR_METRICS_PORT", "0")
os.environ.setdefault("COBALT_RELEASE", "r")  # the release whose pools the operator handles (helm template r)

sys.path.insert(0, str(Path(__file__).parent))
import k8semu
from harness import Operator

ROOT = Path(__file__).resolve().parents[2]
CRDS = ROOT / "charts" / "cobalt" / "crds"


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[k8semu.Cluster]:
    with k8semu.Cluster(k8semu.load_crds(CRDS)) as c:
        yield c


@pytest.fixture(scope="module")
def operator(cluster: k8semu.Cluster, redis_server: object, tmp_path_factory: pytest.TempPathFactory
             ) -> Iterator[Operator]:
    cfg = cluster.kubeconfig(tmp_path_factory.mktemp("kube") / "config")
    mp = pytest.MonkeyPatch()
    mp.setenv("KUBECONFIG", str(cfg))
    mp.setenv("COBALT_REDIS_URL", redis_server.url)  # type: ignore[attr-defined]
    mp.delenv("KUBERNETES_SERVICE_HOST", raising=False)
    try:
        with Operator(["default"]) as op:
            yield op
    finally:
        mp.undo()

"""`helm test`: the chart's test pods, and the platform check they run, against real processes.

The test-platform pod's own command line (from the real helm render) runs here against a real
Redis: it fails while a pool lacks its minWorkers registered workers, passes once a real worker
process has registered, fails on an unreachable Redis without printing its password, and prints
one line per check for `helm test --logs`.
"""

from __future__ import annotations

import subprocess
import sys
from typing import Any

from protocol.local import free_port
from tests.chart.test_chart import by_kind, render
from tests.conftest import RedisServer
from tests.integration.conftest import ROOT, make_platform


def _test_pods(helm: str, *args: str) -> dict[str, dict[str, Any]]:
    return {
        p["metadata"]["name"]: p
        for p in by_kind(render(helm, *args), "Pod")
        if p["metadata"]["annotations"]["helm.sh/hook"] == "test"
    }


def _run(pod: dict[str, Any], env: dict[str, str], timeout: str) -> subprocess.CompletedProcess[str]:
    (c,) = pod["spec"]["containers"]
    assert c["command"][:3] == ["python", "-m", "cobalt_operator.selfcheck"]
    argv = [sys.executable, *c["command"][1:], *c["args"], "--timeout", timeout]  # the last --timeout wins
    return subprocess.run(
        argv,
        env={**env, "PYTHONPATH": f"{ROOT}:{ROOT}/operator"},
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )


def test_test_pods_keep_their_logs_and_check_every_pool(helm: str) -> None:
    from tests.chart.test_chart import MULTI

    pods = _test_pods(helm, "--values", str(MULTI))
    assert set(pods) == {"r-cobalt-test-gateway", "r-cobalt-test-platform"}
    for pod in pods.values():  # kept after success, so `helm test --logs` can read them
        assert pod["metadata"]["annotations"]["helm.sh/hook-delete-policy"] == "before-hook-creation"
        assert pod["metadata"]["labels"]["app.kubernetes.io/component"] == "helm-test"
    (c,) = pods["r-cobalt-test-platform"]["spec"]["containers"]
    assert sorted(c["args"]) == ["--pool=lift:eu:2", "--pool=lift:us:1", "--pool=stack:eu:0"]
    env = {e["name"]: e for e in c["env"]}
    assert env["COBALT_REDIS_URL"]["value"] == "redis://r-cobalt-redis:6379/0"
    assert env["COBALT_REDIS_PASSWORD"]["valueFrom"]["secretKeyRef"]["name"] == "r-cobalt-redis"


def test_platform_check_fails_without_workers_and_passes_once_one_registered(
    helm: str, redis_server: RedisServer
) -> None:
    pod = _test_pods(helm)["r-cobalt-test-platform"]
    plat = make_platform(redis_server)
    env = {**plat.env, "COBALT_REDIS_URL": plat.redis_url}
    try:
        before = _run(pod, env, "2")
        assert before.returncode == 1, before.stdout + before.stderr
        assert "pool lift:local: 0 worker(s) registered" in before.stdout
        assert "FAIL: fewer than minWorkers=1" in before.stdout and "checks failed" in before.stdout

        plat.start_worker("w", 2)  # the check retries while it starts (as pods start after install)
        after = _run(pod, env, "60")
        assert after.returncode == 0, after.stdout + after.stderr
        assert f"redis {plat.redis_url}: reachable" in after.stdout
        assert "pool lift:local: 1 worker(s) registered, 2 slots, 0 used, 0 queued: ok" in after.stdout
        assert after.stdout.strip().endswith("all checks passed")
    finally:
        plat.stop()


def test_platform_check_reports_an_unreachable_redis_without_its_password(helm: str) -> None:
    pod = _test_pods(helm)["r-cobalt-test-platform"]
    url = f"redis://:hunter2@127.0.0.1:{free_port()}/0"
    res = _run(pod, {"COBALT_REDIS_URL": url, "PATH": "/usr/bin:/bin"}, "1")
    assert res.returncode == 1
    assert "FAIL: unreachable" in res.stdout and "hunter2" not in res.stdout + res.stderr

"""The alerting rules: valid (promtool check rules), each alert unit-tested firing and not firing
(promtool test rules), the same file in the chart and in docs, on metrics the services really export."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml
from prometheus_client import REGISTRY

ROOT = Path(__file__).resolve().parents[2]
CHART_RULES = ROOT / "charts" / "cobalt" / "files" / "alerts.yaml"
DOCS_RULES = ROOT / "docs" / "prometheus-rules.yaml"
UNIT_TESTS = Path(__file__).with_name("alerts_test.yaml")


def promtool() -> str:
    exe = shutil.which("promtool")
    if exe is None:
        pytest.fail("promtool is not installed: apt-get install prometheus (make test does this)")
    return exe


def alerts() -> list[dict]:
    return [r for g in yaml.safe_load(CHART_RULES.read_text())["groups"] for r in g["rules"]]


def test_promtool_accepts_the_rules() -> None:
    out = subprocess.run([promtool(), "check", "rules", str(CHART_RULES)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert f"SUCCESS: {len(alerts())} rules found" in out.stdout


def test_promtool_unit_tests_of_every_alert_pass() -> None:
    out = subprocess.run([promtool(), "test", "rules", str(UNIT_TESTS)], capture_output=True, text=True,
                         cwd=UNIT_TESTS.parent)
    assert out.returncode == 0, out.stdout + out.stderr


def test_every_alert_has_a_firing_and_a_quiet_case() -> None:
    tests = yaml.safe_load(UNIT_TESTS.read_text())["tests"]
    cases: dict[str, set[bool]] = {}
    for t in tests:
        for case in t["alert_rule_test"]:
            cases.setdefault(case["alertname"], set()).add(bool(case["exp_alerts"]))
    assert cases == {a["alert"]: {True, False} for a in alerts()}


def test_the_docs_copy_is_the_chart_file() -> None:
    assert DOCS_RULES.read_text() == CHART_RULES.read_text()


def test_the_rules_use_only_metrics_the_services_export() -> None:
    import cobalt_operator.metrics
    import gateway.metrics
    import worker.metrics

    assert cobalt_operator.metrics.ERRORS and gateway.metrics.REDIS_UP and worker.metrics.JOURNALS_WAITING
    exported = set(REGISTRY._names_to_collectors)  # every sample name: _bucket, _total, ...
    used = {m for a in alerts() for m in re.findall(r"\bcobalt_[a-z_]+", a["expr"])}
    assert used and used <= exported, sorted(used - exported)

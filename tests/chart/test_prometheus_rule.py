"""The chart's PrometheusRule: rendered only where the monitoring.coreos.com/v1 API exists, carrying
exactly the rules that promtool checks and unit-tests (charts/cobalt/files/alerts.yaml)."""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

import yaml

CHART = Path(__file__).resolve().parents[2] / "charts" / "cobalt"


def rules(helm: str, *args: str) -> list[dict[str, Any]]:
    cmd = [helm, "template", "r", str(CHART), "--namespace", "default", *args]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=True).stdout
    return [d for d in yaml.safe_load_all(out) if d and d["kind"] == "PrometheusRule"]


def test_prometheus_rule_only_when_the_api_exists_and_equal_to_the_rules_file(helm: str) -> None:
    assert rules(helm) == []
    (rule,) = rules(helm, "--api-versions", "monitoring.coreos.com/v1/PrometheusRule")
    assert rule["spec"] == yaml.safe_load((CHART / "files" / "alerts.yaml").read_text())
    # Annotations keep their Prometheus templates: helm must not have expanded them.
    summaries = [r["annotations"]["summary"] for g in rule["spec"]["groups"] for r in g["rules"]]
    assert all("{{ $labels." in s for s in summaries)
    (also,) = rules(helm, "--api-versions", "monitoring.coreos.com/v1")
    assert also["spec"] == rule["spec"]


def test_prometheus_rule_can_be_turned_off_and_labelled(helm: str) -> None:
    api = ("--api-versions", "monitoring.coreos.com/v1/PrometheusRule")
    assert rules(helm, *api, "--set", "metrics.prometheusRule.enabled=false") == []
    (rule,) = rules(helm, *api, "--set", "metrics.prometheusRule.labels.release=kps")
    assert rule["metadata"]["labels"]["release"] == "kps"

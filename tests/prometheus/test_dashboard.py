"""A real Prometheus (Debian's) scrapes a `cobalt up`-style platform under a loadtest; every dashboard
expression must then show data with the panel's labels, matching what the loadtest itself measured.

The platform (cobalt.promstack.PromStack): Redis, one gateway and the workers that the local
autoscaler (cobalt_operator.local, the policy `cobalt up` runs) starts, each serving /metrics; the
autoscaler's own series are served from this process. Prometheus finds them by file discovery
(cobalt.monitor), scrapes each second, and loads the chart's alerting rules. Workers run lift with a
10 ms physics step (5 substeps instead of 25): a cheap configuration, since this tier checks the
metrics, not the speed.

Tolerances: sessions, slots, workers and queue are exact (gauges, read as the panel's maximum over
the run). Quantiles (the panels' expressions with their 5 min range narrowed to the loadtest's
measurement window, which 5 min of idle ticks before the run would otherwise dominate) must lie within
one histogram bucket of the loadtest's own value: both are interpolated inside the same buckets, and
the gateway's histogram holds the clients' 2 s medians rather than every round trip. The tick median
gets one more allowance: the 8 sessions fill one worker while the other ticks idle, so half the ticks
take under 1 ms and half a few ms, and the median sits on the edge between the two. Prometheus' window
(its samples, a scrape each second, extrapolated to the range) and the loadtest's (its own two
/metrics reads) differ by up to a scrape at each end, which moves that edge; so the panel's median
must lie within one bucket of the loadtest's quantiles 0.5 ± TICK_RANK_SLACK.
"""

from __future__ import annotations

import bisect
import json
import os
import re
import shutil
import subprocess
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from cobalt.promstack import PromStack
from loadtest.stats import histogram_quantile
from tests.prometheus.test_rules import alerts

ROOT = Path(__file__).resolve().parents[2]
DASHBOARD = ROOT / "charts" / "cobalt" / "files" / "dashboard.json"
TASK, REGION = "lift", "promtier"  # a region no other test in this process uses
WORKERS, SLOTS = 2, 32
SMALL, LARGE = 8, 64  # sessions: the cardinality check compares the series after each
TICK_BUCKETS_S = (0.001, 0.0025, 0.005, 0.01, 0.015, 0.02, 0.03, 0.04, 0.05, 0.075, 0.1, 0.2, 0.5)
LATENCY_BUCKETS_S = (0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.5, 1.0)
TICK_RANK_SLACK = 0.1  # two 1 s scrapes of a 10 s window (see the module docstring)
RATE_INTERVAL = "10s"  # Grafana's $__rate_interval for a 1 s scrape
pytestmark = pytest.mark.timeout(300)  # the module's stack (about a minute) counts against its first test


def dashboard_targets() -> list[dict[str, Any]]:
    """Every (panel, expr, legend) of the shipped dashboard."""
    doc = json.loads(DASHBOARD.read_text())
    return [
        {"panel": p["title"], "expr": t["expr"], "legend": t.get("legendFormat", "")}
        for p in doc["panels"]
        for t in p.get("targets", [])
    ]


def substitute(expr: str) -> str:
    """What Grafana sends for the All/All selection of this pool."""
    return (
        expr.replace("$task", TASK).replace("$region", REGION).replace("$__rate_interval", RATE_INTERVAL)
    )


def bucket_index(value: float, bounds: tuple[float, ...]) -> int:
    return bisect.bisect_left(bounds, value)


@pytest.fixture(scope="module")
def stack() -> Iterator[PromStack]:
    old = os.environ.get("COBALT_PHYSICS_TIMESTEP")
    os.environ["COBALT_PHYSICS_TIMESTEP"] = "0.01"  # cheap workers (see the module docstring)
    s = PromStack(TASK, REGION, workers=WORKERS, slots=SLOTS)
    try:
        s.start()
        s.run(SMALL, duration=10.0)
        s.dashboard = {  # type: ignore[attr-defined]
            t["expr"]: s.prom.query_range(substitute(t["expr"]), *s.windows[SMALL], step=1.0)
            for t in dashboard_targets()
        }
        start, end = s.runs[SMALL]["window_t"]
        s.p50_at_end = {  # type: ignore[attr-defined]  (the panel's expression over the loadtest's window)
            t["legend"]: s.prom.query(substitute(t["expr"]).replace("[5m]", f"[{end - start:.0f}s]"), at=end)
            for t in dashboard_targets()
            if t["expr"].startswith("histogram_quantile(0.5,")
        }
        s.alerts = s.prom.api("alerts")["alerts"]  # type: ignore[attr-defined]
        s.rules = s.prom.api("rules")["groups"]  # type: ignore[attr-defined]
        s.run(LARGE, duration=10.0)
        yield s
    finally:
        s.stop()
        if old is None:
            os.environ.pop("COBALT_PHYSICS_TIMESTEP", None)
        else:
            os.environ["COBALT_PHYSICS_TIMESTEP"] = old


def peak(series: list[dict[str, Any]]) -> float:
    return max(v for s in series for _, v in s["values"] if v == v)


@pytest.mark.parametrize("target", dashboard_targets(), ids=lambda t: f"{t['panel']}:{t['legend']}")
def test_every_dashboard_expression_returns_series_with_the_panel_labels(
    stack: PromStack, target: dict[str, Any]
) -> None:
    series = stack.dashboard[target["expr"]]  # type: ignore[attr-defined]
    assert series, f"{target['panel']}: no data for {substitute(target['expr'])}"
    wanted = set(re.findall(r"\{\{\s*(\w+)\s*\}\}", target["legend"]))
    for s in series:
        assert set(s["metric"]) == wanted, (target["panel"], s["metric"])
        if "task" in wanted:
            assert (s["metric"]["task"], s["metric"]["region"]) == (TASK, REGION)
    assert any(v == v for s in series for _, v in s["values"]), "only NaN"


def test_the_dashboard_variables_list_the_pool(stack: PromStack) -> None:
    tasks = stack.prom.api("label/task/values", **{"match[]": "cobalt_operator_workers"})
    match = f'cobalt_operator_workers{{task="{TASK}"}}'
    regions = stack.prom.api("label/region/values", **{"match[]": match})
    assert tasks == [TASK] and regions == [REGION]


def test_gauges_match_what_the_loadtest_drove(stack: PromStack) -> None:
    assert not stack.errors  # the autoscaler's steps all succeeded
    doc = stack.runs[SMALL]
    by_panel = {t["panel"] + t["legend"]: stack.dashboard[t["expr"]] for t in dashboard_targets()}  # type: ignore[attr-defined]
    assert doc["clients"]["assigned"] == SMALL
    assert peak(by_panel["Live sessions{{task}}/{{region}}"]) == doc["clients"]["assigned"]
    assert peak(by_panel["Slots used{{task}}/{{region}}"]) == doc["clients"]["assigned"]
    # Every client got a slot at once (capacity 64): the loadtest saw no queue, nor does the panel.
    assert doc["latency_ms"]["queue_wait_ms"]["n"] == 0
    assert peak(by_panel["Queue length{{task}}/{{region}}"]) == 0
    assert peak(by_panel["Workers: desired vs actualactual {{task}}/{{region}}"]) == WORKERS
    assert peak(by_panel["Workers: desired vs actualdesired {{task}}/{{region}}"]) == WORKERS
    decisions = by_panel["Scale decisions (15 min){{reason}}"]
    assert peak(decisions) > 0


def test_quantiles_match_the_loadtest_within_one_bucket(stack: PromStack) -> None:
    doc = stack.runs[SMALL]
    tick = stack.p50_at_end["p50 {{task}}/{{region}}"]  # type: ignore[attr-defined]
    assert len(tick) == 1
    prom_s, buckets = tick[0]["value"], doc["worker"]["tick_buckets"]
    low, high = (histogram_quantile(buckets, 0.5 + d) for d in (-TICK_RANK_SLACK, TICK_RANK_SLACK))
    index = bucket_index(prom_s, TICK_BUCKETS_S)
    lowest, highest = bucket_index(low, TICK_BUCKETS_S) - 1, bucket_index(high, TICK_BUCKETS_S) + 1
    assert lowest <= index <= highest, (prom_s * 1e3, low * 1e3, high * 1e3, buckets)
    # Clients report their median round trip each 2 s; the loadtest has every round trip.
    rtt = stack.p50_at_end["p50"]  # type: ignore[attr-defined]
    prom_rtt, load_rtt = rtt[0]["value"], doc["latency_ms"]["e2e_ms"]["p50"] / 1e3
    gap = bucket_index(prom_rtt, LATENCY_BUCKETS_S) - bucket_index(load_rtt, LATENCY_BUCKETS_S)
    assert abs(gap) <= 1, (prom_rtt, load_rtt)


def test_series_count_does_not_grow_with_sessions(stack: PromStack) -> None:
    assert stack.runs[LARGE]["clients"]["assigned"] >= LARGE // 2, stack.runs[LARGE]["clients"]
    small, large = stack.series_sets[SMALL], stack.series_sets[LARGE]
    assert stack.series[LARGE] == stack.series[SMALL], (sorted(large - small), sorted(small - large))


LOAD_ALERTS = {"CobaltWorkerTickOverruns", "CobaltCommandLatencyHigh"}  # depend on this shared machine


def test_rules_evaluate_and_none_is_even_pending_after_a_healthy_run(stack: PromStack) -> None:
    rules = [r for g in stack.rules for r in g["rules"]]  # type: ignore[attr-defined]
    assert len(rules) == len(alerts()) and all(r["health"] == "ok" for r in rules), rules
    active = [a["labels"]["alertname"] for a in stack.alerts]  # type: ignore[attr-defined]
    # what fired and at which value, and the run's re-homes (a worker lost under load moves sessions)
    why = [(a["labels"]["alertname"], a.get("state"), a.get("value")) for a in stack.alerts]  # type: ignore[attr-defined]
    assert not set(active) - LOAD_ALERTS, (why, stack.runs[SMALL].get("messages", {}).get("received"))


def test_promtool_finds_nothing_to_lint_on_any_target(stack: PromStack) -> None:
    promtool = shutil.which("promtool")
    assert promtool, "promtool is not installed: apt-get install prometheus (make test does this)"
    targets = stack.prom.api("targets")["activeTargets"]
    assert {t["labels"]["job"] for t in targets} == {"gateway", "worker", "operator"}
    for t in targets:
        with urllib.request.urlopen(t["scrapeUrl"], timeout=5) as resp:
            text = resp.read()
        out = subprocess.run([promtool, "check", "metrics"], input=text, capture_output=True, timeout=30)
        assert out.returncode == 0 and not out.stdout.strip() and not out.stderr.strip(), (
            t["scrapeUrl"], out.stdout.decode(), out.stderr.decode()
        )

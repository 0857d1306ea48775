"""capacity model, cost arithmetic, the 20 Hz criterion, step search, report formatting, prom parsing."""

from __future__ import annotations

import json
import math
from typing import Any

import pytest

from loadtest import model, prom, report
from loadtest.scenarios import Criterion, StepSearch, meets, plan_markdown
from loadtest.stats import summarize


def run_doc(
    n: int = 10,
    workers: int = 1,
    tick: float = 10.0,
    overruns: float = 0.0,
    e2e: float = 40.0,
    served: int | None = None,
    video: bool = False,
) -> dict[str, Any]:
    """A run document as runner.aggregate writes it, with linear costs: easy to check by hand."""
    served = n if served is None else served
    lat = summarize([e2e] * 5).as_dict()
    return {
        "kind": "run",
        "config": {
            "clients": n,
            "duration": 10.0,
            "workers": workers,
            "slots": n,
            "threads": 2,
            "capacity": n,
            "local_platform": True,
            "url": "",
            "video": video,
            "video_size": "128",
            "record": False,
            "mode": "mixed",
            "rate": 20.0,
            "churn": 0.0,
            "procs": 1,
            "ramp": 1.0,
        },
        "physics": {"timestep_s": 0.002, "substeps": 25, "rate_hz": 20.0},
        "window_s": 5.0,
        "clients": {"n": n, "assigned": served, "served": served, "reported": n, "modes": {"pose": n}},
        "latency_ms": {
            "c2g_ms": summarize([1.0, 2.0, 3.0]).as_dict(),
            "e2e_ms": lat,
            "frame_ms": summarize([]).as_dict(),
            "assign_ms": lat,
            "queue_wait_ms": summarize([]).as_dict(),
        },
        "messages": {
            "sent": {"cmd": 100},
            "sent_total": 100,
            "received": {"state": 90},
            "received_total": 90,
            "dropped": 0,
            "gateway_received": 100,
            "bytes_sent": 1,
            "bytes_received": 1,
            "frames": 0,
        },
        "errors": {},
        "worker": {
            "ticks": 100.0,
            "overruns": overruns,
            "overrun_fraction": overruns / 100,
            "tick_p50_ms": tick,
            "tick_p99_ms": tick * 2,
            "tick_mean_ms": tick,
            "video_bytes": 5000.0 * n if video else 0.0,
        },
        "cost": {
            "idle": {
                "seconds": 1.5,
                "cores": {"redis": 0.01, "gateway": 0.02, "worker-0": 0.05 * workers},
                "redis_per_s": {
                    "total_commands_processed": 10.0,
                    "total_net_input_bytes": 100.0,
                    "total_net_output_bytes": 100.0,
                },
            },
            "window": {
                "seconds": 5.0,
                "cores": {
                    "redis": 0.01 + 0.002 * n,
                    "gateway": 0.02 + 0.005 * n,
                    "worker-0": 0.05 * workers + (0.02 if video else 0.01) * n,
                },
                "redis_per_s": {
                    "total_commands_processed": 10.0 + 60.0 * n,
                    "total_net_input_bytes": 100.0 + 4000.0 * n,
                    "total_net_output_bytes": 100.0 + 6000.0 * n,
                },
            },
            "client_bytes_per_s": {"sent": 3000.0 * n, "received": 8000.0 * n},
        },
        "memory": {
            "peak_rss_bytes": {"redis": 2**23, "worker-0": 2**27, "gateway": 2**26},
            "peak_vram_bytes": None,
        },
        "generator": [{"proc": 0, "pid": 1, "cpu_fraction": 0.1, "cpu_peak_fraction": 0.2, "wall_s": 10.0}],
        "warnings": [],
    }


def test_costs_from_run_recovers_linear_costs() -> None:
    c = model.costs_from_run(run_doc(10), run_doc(10, video=True))
    assert c.worker_fixed_cores == pytest.approx(0.05)
    assert c.worker_cores_per_session == pytest.approx(0.01)
    assert c.worker_cores_per_session_video == pytest.approx(0.02)
    assert c.gateway_cores_per_client == pytest.approx(0.005)
    assert c.redis_ops_per_session_s == pytest.approx(60.0)
    assert c.redis_bytes_per_session_s == pytest.approx(10_000.0)
    assert c.client_bytes_per_session_s == pytest.approx(8000.0)
    assert c.video_bytes_per_session_s == pytest.approx(1000.0)  # 5000·n bytes over a 5 s window, per session


def test_prediction_matches_a_linear_platform_exactly() -> None:
    c = model.costs_from_run(run_doc(10))
    big = run_doc(64)
    err = model.errors(model.predict(c, 64, 1), model.measured(big))
    assert all(abs(e) < 1e-9 for e in err.values() if e is not None)


def test_errors_none_without_measurement() -> None:
    assert model.errors({"a": 1.0}, {"a": 0.0}) == {"a": None}
    assert model.errors({"a": 1.5}, {"a": 1.0})["a"] == pytest.approx(0.5)


def test_plan_arithmetic() -> None:
    c = model.costs_from_run(run_doc(10))
    a = model.Assumptions(
        node_cores=8,
        node_price=1.0,
        utilization=0.5,
        slots_per_worker=50,
        video=False,
        egress_price=0.1,
        demos_per_user_hour=100.0,
    )
    p = model.plan(c, a, operators=3000, regions=3)
    r = p["per_region"]
    assert p["operators_per_region"] == 1000
    # 4 cores budget / (0.01 + 0.05/50) = 363 sessions per node
    assert r["sessions_per_worker_node"] == 363 and r["worker_nodes"] == 3
    assert r["clients_per_gateway"] == 96 and r["gateways"] == 11  # (0.5 − 0.02) / 0.005
    assert r["redis_shards"] == 5  # (0.01 + 1000·0.002) / 0.5 → 4.02 → 5
    assert r["egress_gbps"] == pytest.approx(1000 * 8000 * 8 / 1e9)
    assert p["nodes_total"] == (3 + 2) * 3
    egress_h = 1000 * 8000 * 3 * 3600 / 1e9 * 0.1
    assert p["cost_per_hour"] == pytest.approx(15 * 1.0 + egress_h)
    assert p["cost_per_1000_demos"] == pytest.approx(p["cost_per_hour"] / (3000 * 100) * 1000)


def test_plan_without_price_gives_no_cost_and_video_uses_video_cost() -> None:
    c = model.costs_from_run(run_doc(10), run_doc(10, video=True))
    p = model.plan(c, model.Assumptions(node_price=None, video=True), 100, 1)
    assert p["cost_per_hour"] is None and p["cost_per_1000_demos"] is None and p["video_cost_measured"]
    p_off = model.plan(c, model.Assumptions(node_price=None, video=False), 100, 1)
    assert p_off["per_region"]["sessions_per_worker_node"] > p["per_region"]["sessions_per_worker_node"]
    md = plan_markdown(p, [])
    assert "n/a (no --node-price)" in md and "Assumptions" in md


def test_cost_per_1000() -> None:
    assert report.cost_per_1000(0.92, 8, 120) == pytest.approx(0.92 / 960 * 1000)
    assert report.cost_per_1000(0.92, 0, 120) is None


def test_criterion() -> None:
    c = Criterion()
    assert meets(run_doc(), c) == (True, "ok")
    assert not meets(run_doc(tick=60.0), c)[0]
    assert not meets(run_doc(overruns=5.0), c)[0]
    assert meets(run_doc(overruns=4.0), c)[0]
    assert not meets(run_doc(e2e=100.0), c)[0]
    assert "served" in meets(run_doc(served=9), c)[1]


@pytest.mark.parametrize(
    ("doc", "says"),
    [
        (run_doc(tick=60.0), "median tick 60.0 ms > 50 ms"),
        (run_doc(overruns=5.0), "overruns"),
        (run_doc(e2e=120.0), "e2e p95 120.0 ms >= 100 ms"),
        (run_doc(served=9), "clients served"),
    ],
)
def test_a_run_report_ends_with_the_verdict_and_the_criterion_that_failed(doc: dict, says: str) -> None:
    last = report.run_markdown(doc).rstrip().splitlines()[-1]
    assert last.startswith("**verdict: not sustained**") and says in last, last


def test_a_sustained_run_says_so_last() -> None:
    last = report.run_markdown(run_doc()).rstrip().splitlines()[-1]
    assert last.startswith("**verdict: sustained**") and "median tick" in last


def test_scaling_and_cost_reports_end_with_a_verdict() -> None:
    rows = report.scaling_rows([run_doc(1), run_doc(4), run_doc(8, tick=80.0)])
    last = report.scaling_markdown(rows, video=False).rstrip().splitlines()[-1]
    assert "sustained up to 4 users" in last and "not sustained** at 8 users (median tick 80.0 ms" in last
    all_ok = report.scaling_markdown(report.scaling_rows([run_doc(1)]), video=False)
    assert all_ok.rstrip().splitlines()[-1].startswith("**verdict: sustained** at every point")
    doc = {
        "criterion": Criterion().__dict__,
        "price_per_hour": 0.92,
        "demos_per_user_hour": 120.0,
        "vectorized": {
            "sustained": 48,
            "cost_per_1000": 0.16,
            "steps": [
                {"sessions": 48, "ok": True},
                {"sessions": 96, "ok": False, "why": "e2e p95 130 ms >= 100 ms"},
            ],
        },
        "ratio": None,
    }
    last = report.cost_markdown(doc).rstrip().splitlines()[-1]
    assert (
        last == "**verdict:** vectorized sustained 48 sessions; not sustained at 96: e2e p95 130 ms >= 100 ms"
    )


@pytest.mark.parametrize("limit", [1, 2, 3, 5, 7, 12, 37, 100, 255])
def test_step_search_finds_the_limit(limit: int) -> None:
    s = StepSearch(start=2, maximum=256)
    while (n := s.next()) is not None:
        s.record(n, n <= limit)
    assert s.best <= limit
    assert s.best >= limit - max(1, math.ceil(limit * 0.125))
    assert len(s.tried) <= 16


def test_step_search_capped() -> None:
    s = StepSearch(start=4, maximum=16)
    while (n := s.next()) is not None:
        s.record(n, True)
    assert s.best == 16 and [n for n, _ in s.tried] == [4, 8, 16]


def test_run_markdown_has_every_table() -> None:
    md = report.run_markdown(run_doc(4))
    for needle in (
        "client→gateway",
        "command→state",
        "median (p50)",
        "overruns",
        "dropped",
        "peak RSS",
        "n/a on CPU",
        "timestep 2 ms × 25 substeps = 50 ms",
        "load generator",
    ):
        assert needle in md


def test_scaling_table_never_invents_published_figures() -> None:
    rows = report.scaling_rows([run_doc(1), run_doc(4)])
    md = report.scaling_markdown(rows, video=False)
    assert md.count(report.NOT_PUBLISHED) >= 2
    assert "186.7" in md and "issue #6" in md  # quoted with its source only
    assert rows[1]["users"] == 4 and rows[1]["peak_ram_bytes"] == 2**27


def test_cost_markdown() -> None:
    doc = {
        "criterion": Criterion().__dict__,
        "price_per_hour": 0.92,
        "demos_per_user_hour": 120.0,
        "vectorized": {"sustained": 48, "cost_per_1000": 0.16, "steps": [{"sessions": 48, "ok": True}]},
        "per-session": {"sustained": 6, "cost_per_1000": 1.28, "steps": [{"sessions": 8, "ok": False}]},
        "ratio": 8.0,
    }
    md = report.cost_markdown(doc)
    assert "**8.0×**" in md and "4× cost reduction" in md and "8✗" in md


def test_json_is_strict() -> None:
    out = report.jsonable({"a": math.nan, "b": [math.inf, 1.0], "c": (1, 2)})
    assert json.loads(json.dumps(out, allow_nan=False)) == {"a": None, "b": ["+Inf", 1.0], "c": [1, 2]}


def test_prom_parse_and_delta() -> None:
    text = (
        "# TYPE cobalt_worker_tick_seconds histogram\n"
        'cobalt_worker_tick_seconds_bucket{task="lift",region="local",le="0.01"} 3.0\n'
        'cobalt_worker_tick_seconds_bucket{task="lift",region="local",le="+Inf"} 5.0\n'
        'cobalt_worker_tick_seconds_count{task="lift",region="local"} 5.0\n'
        'cobalt_worker_tick_seconds_sum{task="lift",region="local"} 0.2\n'
        "# TYPE cobalt_worker_tick_overruns_total counter\n"
        'cobalt_worker_tick_overruns_total{task="lift",region="local"} 2.0\n'
        'cobalt_worker_tick_overruns_total{task="cube",region="local"} 1.0\n'
    )
    s = prom.parse(text)
    assert s.counter("cobalt_worker_tick_overruns") == 3.0
    assert s.buckets["cobalt_worker_tick_seconds"] == [(0.01, 3.0), (math.inf, 5.0)]
    d = prom.delta(s, prom.parse(text.replace(" 3.0\n", " 1.0\n", 1)))
    assert d.buckets["cobalt_worker_tick_seconds"] == [(0.01, 2.0), (math.inf, 0.0)]
    assert d.counter("cobalt_worker_tick_overruns") == 0.0
    assert prom.delta(s, None) is s

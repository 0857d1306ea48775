"""benchmarks/goal_rows.py's arithmetic and table, without running a platform."""

from __future__ import annotations

from typing import Any

import pytest

from benchmarks.goal_rows import fill_physics, table


def _run(label: str, ticks: float, platform: float, physics: float | None) -> dict[str, Any]:
    cpu = {"platform_mcores": platform, "physics_mcores": physics}
    if physics:
        cpu["overhead"] = (platform - physics) / physics
    return {"label": label, "ticks": ticks, "overruns": 0.5, "tick_p50_ms": 50.0, "e2e_p50_ms": 80.0,
            "e2e_p95_ms": 140.0, "served": 64, "cpu": cpu}


def test_a_base_without_the_physics_metric_gets_this_trees_physics_per_tick() -> None:
    rows = [_run("new", 400, 30.0, 10.0), _run("new", 600, 40.0, 15.0), _run("base", 300, 36.0, None)]
    fill_physics(rows)
    base = rows[2]["cpu"]
    assert base["physics_mcores"] == pytest.approx(0.025 * 300)  # 10/400 and 15/600 per tick
    assert base["overhead"] == pytest.approx((36.0 - 7.5) / 7.5)
    assert base["physics_estimated"] is True
    assert "physics_estimated" not in rows[0]["cpu"] and rows[0]["cpu"]["overhead"] == pytest.approx(2.0)


def test_the_table_has_every_goal_row_with_both_sides() -> None:
    cost = {"vectorized": {"sustained": 56}, "per-session": {"sustained": 18}, "ratio": 56 / 18}
    res = {
        "row64": [_run("base", 300, 36.0, None), _run("new", 400, 30.0, 10.0)],
        "row256": [_run("base", 100, 5.0, 1.0), _run("new", 200, 5.0, 2.0)],
        "gateway": [
            {"label": lab, "clients": n, "gateway_mcores_per_client_at_rate": v}
            for n in (24, 64, 256) for lab, v in (("base", 6.0), ("new", None))
        ],
        "video": {"base": {"vectorized": {"sustained": 8}}, "new": {"vectorized": {"sustained": 9}}},
        "cost": {"base": cost, "new": cost},
    }
    fill_physics(res["row64"])
    md = table(res, "abc123").splitlines()
    assert md[0] == "| goal row | goal | base `abc123` | this tree |"
    rows = [line for line in md if line.startswith("| ") and "goal row" not in line]
    assert len(rows) == 8  # six goal rows, the gateway's at three client counts
    assert "| 50 % (50.0 ms) | 50 % (50.0 ms) |" in rows[0]
    assert "*" in rows[1].split("|")[3]  # the base's physics was estimated, and says so
    assert rows[3].endswith("| 6.00 | n/a |")
    assert rows[6].endswith("| 8 | 9 |") and "3.1x (56 vs 18)" in rows[7]

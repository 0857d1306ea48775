"""Filter rules, masks written without touching data, summary tables and histogram PNGs."""

from __future__ import annotations

import math
from pathlib import Path

import h5py
import numpy as np
import pytest

from dataset.episode import Episode, compute_metrics
from dataset.filtering import (
    Equals,
    Flag,
    Percentile,
    SuccessOnly,
    Threshold,
    apply_filter,
    parse_rule,
    select_demos,
    train_valid_split,
)
from dataset.robomimic import DemoFileWriter, DemoInfo, make_env_args, read_demo_infos, read_mask
from dataset.stats import format_table, metric_distributions, render_metric_histograms, summary_rows


def synthetic_episode(n: int, seed: int, success: bool) -> Episode:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.05
    ep = Episode(actions=rng.normal(size=(n, 3)), states=rng.normal(size=(n, 5)),
                 obs={"eef_pos": rng.normal(size=(n, 3))}, worker_applied=t, operator="alice",
                 success=success, start_time=0.0, end_time=float(t[-1]))
    ep.metrics = compute_metrics(ep)
    return ep


def info(name: str, path: float, success: bool = True, operator: str = "alice", device: str = "vr",
         task: str = "lift", dur: float = 60.0, end_reason: str = "", jitter: float = 1.0) -> DemoInfo:
    return DemoInfo(name, 100, {
        "success": success, "operator": operator, "device": device, "task": task, "interrupted": False,
        "start_time": 0.0, "end_time": dur, "end_reason": end_reason, "metric_path_length_m": path,
        "metric_jitter_trans_mps2": jitter, "metric_completion_time_s": dur / 2,
    })


DEMOS = [
    info("demo_0", 1.0), info("demo_1", 2.0, operator="bob"), info("demo_2", 3.0, success=False),
    info("demo_3", 4.0, device="phone", jitter=math.nan), info("demo_4", 5.0, end_reason="reset"),
]


def test_percentile_keeps_within_50th() -> None:
    assert select_demos(DEMOS, [Percentile("path_length_m", 50)]) == ["demo_0", "demo_1", "demo_2"]
    assert select_demos(DEMOS, [Percentile("metric_path_length_m", 50, ">=")]) == ["demo_2", "demo_3",
                                                                                  "demo_4"]


def test_threshold_success_equality_and_nan() -> None:
    assert select_demos(DEMOS, [Threshold("path_length_m", ">=", 4.0)]) == ["demo_3", "demo_4"]
    assert select_demos(DEMOS, [SuccessOnly()]) == ["demo_0", "demo_1", "demo_3", "demo_4"]
    assert select_demos(DEMOS, [Equals("operator", "bob")]) == ["demo_1"]
    assert select_demos(DEMOS, [Equals("device", "vr", negate=True)]) == ["demo_3"]
    # NaN (unmeasured) never passes a threshold
    assert "demo_3" not in select_demos(DEMOS, [Threshold("jitter_trans_mps2", "<=", 100.0)])
    # rules chain: percentile among successful demos only (paths 1, 2, 4, 5 → median 3)
    assert select_demos(DEMOS, [SuccessOnly(), Percentile("path_length_m", 50)]) == ["demo_0", "demo_1"]


def test_parse_rule() -> None:
    assert parse_rule("success") == Flag("success", True)
    assert parse_rule("not_interrupted") == Flag("interrupted", False)
    assert parse_rule("path_length_m<=p50") == Percentile("path_length_m", 50.0, "<=")
    assert parse_rule("jitter_trans_mps2 >= 2.5") == Threshold("jitter_trans_mps2", ">=", 2.5)
    assert parse_rule("operator==alice") == Equals("operator", "alice")
    with pytest.raises(ValueError):
        parse_rule("path_length_m < 3")


def test_apply_filter_writes_mask_only(tmp_path: Path) -> None:
    path = tmp_path / "demos.hdf5"
    w = DemoFileWriter(path, make_env_args("t"))
    for i in range(4):
        w.append_demo(synthetic_episode(4 + i, seed=i, success=i != 1))
    with h5py.File(path, "r") as f:
        before = {n: f[f"data/{n}/actions"][()].copy() for n in f["data"]}
    names = apply_filter(path, "good", ["success", "path_length_m<=p50"])
    assert read_mask(path, "good") == names and len(names) == 2
    assert set(names) <= {"demo_0", "demo_2", "demo_3"}
    sub = apply_filter(path, "good_bob", ["operator==alice"], base_mask="good")
    assert sub == names
    with h5py.File(path, "r") as f:
        for n, a in before.items():
            np.testing.assert_array_equal(f[f"data/{n}/actions"][()], a)
    train, valid = train_valid_split([d.name for d in read_demo_infos(path)], 0.25)
    assert len(valid) == 1 and sorted(train + valid) == [f"demo_{i}" for i in range(4)]


def test_summary_rows_per_group() -> None:
    rows = summary_rows(DEMOS, by="operator")
    by = {r["operator"]: r for r in rows}
    assert [r["operator"] for r in rows] == ["alice", "bob", "ALL"]
    assert by["alice"]["demos"] == 4 and by["alice"]["successes"] == 3
    assert by["alice"]["hours"] == pytest.approx(4 * 60 / 3600)
    assert by["alice"]["reset_rate"] == pytest.approx(0.25)
    assert by["ALL"]["frames"] == 500 and by["ALL"]["success_rate"] == pytest.approx(0.8)
    assert by["ALL"]["mean_completion_s"] == pytest.approx(30.0)
    assert {r["device"] for r in summary_rows(DEMOS, by="device")} == {"phone", "vr", "ALL"}
    assert "alice" in format_table(rows)


def test_histogram_png(tmp_path: Path) -> None:
    dist = metric_distributions(DEMOS, ["path_length_m", "jitter_trans_mps2"])
    assert list(dist["jitter_trans_mps2"]) == [1.0, 1.0, 1.0, 1.0]  # NaN left out
    out = tmp_path / "metrics.png"
    render_metric_histograms(dist, out, title="test")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_equality_compares_numbers_as_numbers_and_text_as_text() -> None:
    demos = [info("demo_0", 1.0), info("demo_1", 2.0, success=False), info("demo_2", 3.0, end_reason="reset")]
    for text in ("success==1", "success==1.0", "success==True"):
        assert select_demos(demos, [parse_rule(text)]) == ["demo_0", "demo_2"], text
    assert select_demos(demos, [parse_rule("path_length_m==2")]) == ["demo_1"]
    assert select_demos(demos, [parse_rule("end_reason!=reset")]) == ["demo_0", "demo_1"]


def test_bad_rules_are_rule_errors_that_list_the_valid_names() -> None:
    from dataset.filtering import RuleError, check_rules

    with pytest.raises(RuleError, match="expected success, not_interrupted"):
        parse_rule("path_length_m < 3")
    with pytest.raises(RuleError, match="neither a number"):
        parse_rule("path_length_m<=short")
    with pytest.raises(RuleError, match=r"no attribute or metric 'path_lenght_m'.*valid: .*path_length_m"):
        check_rules([parse_rule("path_lenght_m<=p50")], DEMOS)
    good = ("success", "not_interrupted", "operator==bob", "path_length_m<=1")
    check_rules([parse_rule(r) for r in good], DEMOS)


def test_discarded_demos_are_not_counted_and_end_reasons_and_verdicts_are() -> None:
    demos = [
        info("demo_0", 1.0, end_reason="end"),
        info("demo_1", 2.0, end_reason="reset"),
        info("demo_2", 3.0, end_reason="discard"),
        DemoInfo("demo_3", 10, {**info("x", 1.0, success=False, end_reason="end").attrs,
                                "metric_operator_success": 1.0}),
    ]
    rows = {r["end_reason"]: r for r in summary_rows(demos, by="end_reason")}
    assert set(rows) == {"end", "reset", "ALL"} and rows["ALL"]["demos"] == 3
    end = rows["end"]
    assert (end["successes"], end["operator_successes"], end["operator_verdicts"]) == (1, 1, 1)


def test_the_plotted_completion_time_is_the_tables() -> None:
    demos = [info("demo_0", 1.0, dur=10.0), info("demo_1", 1.0, dur=40.0, success=False),
             info("demo_2", 1.0, dur=20.0)]
    (everything,) = [r for r in summary_rows(demos) if r["task"] == "ALL"]
    plotted = metric_distributions(demos, ["completion_time_s"])["completion_time_s"]
    assert list(plotted) == [5.0, 10.0] and everything["mean_completion_s"] == pytest.approx(plotted.mean())

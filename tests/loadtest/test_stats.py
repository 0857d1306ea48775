"""statistics: summaries, percentiles, Prometheus histogram quantiles, drop counting."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from loadtest.stats import (
    EMPTY,
    GapCounter,
    Summary,
    bucket_delta,
    fmt_ms,
    histogram_quantile,
    merge_buckets,
    percentile,
    summarize,
)

INF = math.inf


def test_empty_summary_is_nan_and_na() -> None:
    s = summarize([])
    assert s.n == 0 and math.isnan(s.mean) and math.isnan(s.p99)
    assert fmt_ms(s) == "n/a"
    assert EMPTY.as_dict()["p50"] is None


def test_single_value() -> None:
    s = summarize([5.0])
    assert (s.n, s.mean, s.std, s.p50, s.p99, s.min, s.max) == (1, 5.0, 0.0, 5.0, 5.0, 5.0, 5.0)


def test_known_values() -> None:
    s = summarize([1, 2, 3, 4, 5, 6, 7, 8, 9, 10])
    assert s.mean == 5.5
    assert s.std == pytest.approx(3.0276503540974917)  # sample std (ddof=1)
    assert s.p50 == 5.5 and s.p95 == pytest.approx(9.55) and s.p99 == pytest.approx(9.91)
    assert fmt_ms(s) == "5.5 ± 3.0"


def test_non_finite_ignored() -> None:
    assert summarize([1.0, math.nan, math.inf, 3.0]).n == 2


@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=200), st.floats(0, 100))
def test_percentile_matches_numpy(values: list[float], q: float) -> None:
    assert percentile(sorted(values), q) == pytest.approx(float(np.percentile(values, q)), rel=1e-9, abs=1e-6)


@given(st.lists(st.floats(-1e6, 1e6), min_size=2, max_size=200))
def test_summary_matches_numpy(values: list[float]) -> None:
    s = summarize(values)
    assert s.mean == pytest.approx(float(np.mean(values)), abs=1e-6)
    assert s.std == pytest.approx(float(np.std(values, ddof=1)), rel=1e-6, abs=1e-6)
    assert s.min <= s.p50 <= s.p95 <= s.p99 <= s.max


def test_percentile_range_checked() -> None:
    with pytest.raises(ValueError):
        percentile([1.0], 101)
    assert math.isnan(percentile([], 50))


def test_summary_roundtrip_dict() -> None:
    s = summarize([1.0, 2.0, 4.0])
    assert Summary.from_dict(s.as_dict()) == s
    assert Summary.from_dict(EMPTY.as_dict()).n == 0


# ------------------------------------------------------------ histograms
B = [(0.01, 10.0), (0.02, 30.0), (0.05, 40.0), (INF, 40.0)]


def test_histogram_quantile_interpolates_like_prometheus() -> None:
    assert histogram_quantile(B, 0.25) == pytest.approx(0.01)  # rank 10 is the top of bucket 1
    assert histogram_quantile(B, 0.5) == pytest.approx(0.015)  # rank 20: halfway through (0.01, 0.02]
    assert histogram_quantile(B, 1.0) == pytest.approx(0.05)
    assert histogram_quantile(B, 0.0) == pytest.approx(0.0)


def test_histogram_quantile_top_bucket_is_last_finite_bound() -> None:
    assert histogram_quantile([(0.01, 1.0), (INF, 10.0)], 0.99) == 0.01


def test_histogram_quantile_empty_and_range() -> None:
    assert math.isnan(histogram_quantile([], 0.5))
    assert math.isnan(histogram_quantile([(0.1, 0.0), (INF, 0.0)], 0.5))
    with pytest.raises(ValueError):
        histogram_quantile(B, 1.5)


def test_histogram_quantile_close_to_sample_median() -> None:
    rng = random.Random(3)
    xs = [rng.uniform(0.0, 0.1) for _ in range(20000)]
    bounds = [i / 100 for i in range(1, 11)] + [INF]
    buckets = [(le, float(sum(x <= le for x in xs))) for le in bounds]
    assert histogram_quantile(buckets, 0.5) == pytest.approx(float(np.median(xs)), abs=0.002)


def test_bucket_delta_and_merge() -> None:
    before = [(0.01, 4.0), (INF, 5.0)]
    after = [(0.01, 10.0), (INF, 12.0)]
    assert bucket_delta(after, before) == [(0.01, 6.0), (INF, 7.0)]
    assert bucket_delta(after, None) == after
    assert merge_buckets([before, after]) == [(0.01, 14.0), (INF, 17.0)]


# ------------------------------------------------------------ drops
def test_gap_counter_counts_missing_steps() -> None:
    g = GapCounter()
    for step in (1, 2, 3, 6, 7):
        g.feed(0, step)
    assert g.dropped == 2 and g.received == 5


def test_gap_counter_new_episode_is_not_a_drop() -> None:
    g = GapCounter()
    for ep, step in ((0, 1), (0, 2), (1, 1), (1, 2), (1, 4)):
        g.feed(ep, step)
    assert g.dropped == 1


def test_gap_counter_repeat_or_reorder_is_not_a_drop() -> None:
    g = GapCounter()
    for step in (1, 2, 2, 1, 3):
        g.feed(0, step)
    assert g.dropped == 0


@given(st.lists(st.booleans(), min_size=1, max_size=300))
def test_gap_counter_exact_for_any_loss_pattern(kept: list[bool]) -> None:
    g = GapCounter()
    steps = [i + 1 for i, k in enumerate(kept) if k]
    for s in steps:
        g.feed(0, s)
    # losses before the first state received are not visible (nothing to compare with)
    assert g.dropped == (steps[-1] - steps[0] + 1 - len(steps) if steps else 0)

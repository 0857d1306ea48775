"""Statistics of a run: summaries of samples, Prometheus histogram quantiles, drop counting.

Pure functions (no I/O, no clock) so every number in a report can be checked by a unit test.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass

NAN = float("nan")


@dataclass(frozen=True)
class Summary:
    """n, mean ± sample std (ddof=1), p50/p95/p99 (linear interpolation), min, max; NaN when empty."""

    n: int
    mean: float
    std: float
    p50: float
    p95: float
    p99: float
    min: float
    max: float

    def as_dict(self) -> dict[str, float]:
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, float | None]) -> Summary:
        return cls(**{k: (NAN if d.get(k) is None else d[k]) for k in cls.__dataclass_fields__})  # type: ignore[arg-type]


EMPTY = Summary(0, NAN, NAN, NAN, NAN, NAN, NAN, NAN)


def percentile(sorted_values: Sequence[float], q: float) -> float:
    """The q-th percentile (0..100) of already sorted values, numpy's default 'linear' method."""
    if not sorted_values:
        return NAN
    if not 0.0 <= q <= 100.0:
        raise ValueError(f"percentile {q} outside 0..100")
    pos = (len(sorted_values) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(sorted_values) - 1)
    frac = pos - lo
    return sorted_values[lo] + (sorted_values[hi] - sorted_values[lo]) * frac


def summarize(values: Iterable[float]) -> Summary:
    """Summary of finite samples; NaN and infinities are ignored (they are not latencies)."""
    data = sorted(v for v in values if math.isfinite(v))
    n = len(data)
    if n == 0:
        return EMPTY
    mean = math.fsum(data) / n
    std = math.sqrt(math.fsum((x - mean) ** 2 for x in data) / (n - 1)) if n > 1 else 0.0
    return Summary(
        n, mean, std, percentile(data, 50), percentile(data, 95), percentile(data, 99), data[0], data[-1]
    )


# ------------------------------------------------------------ Prometheus histograms
Buckets = list[tuple[float, float]]  # (upper bound `le`, cumulative count), ascending, last le = +inf


def bucket_delta(after: Buckets, before: Buckets | None) -> Buckets:
    """Observations between two scrapes of the same cumulative histogram."""
    if not before:
        return list(after)
    prev = dict(before)
    return [(le, count - prev.get(le, 0.0)) for le, count in after]


def merge_buckets(many: Iterable[Buckets]) -> Buckets:
    """Sum histograms with identical bucket bounds (several workers' tick times)."""
    total: dict[float, float] = {}
    for buckets in many:
        for le, count in buckets:
            total[le] = total.get(le, 0.0) + count
    return sorted(total.items())


def histogram_quantile(buckets: Buckets, q: float) -> float:
    """Prometheus' histogram_quantile: linear interpolation inside the bucket holding rank q·n.

    Resolution is the bucket width, so a report states it; above the last finite bound the answer
    is that bound (as Prometheus does). q in 0..1; NaN without observations.
    """
    if not 0.0 <= q <= 1.0:
        raise ValueError(f"quantile {q} outside 0..1")
    if not buckets or buckets[-1][1] <= 0:
        return NAN
    total = buckets[-1][1]
    rank = q * total
    prev_le, prev_count = 0.0, 0.0
    for le, count in buckets:
        if count >= rank:
            if math.isinf(le):
                return prev_le
            if count == prev_count:
                return le
            return prev_le + (le - prev_le) * (rank - prev_count) / (count - prev_count)
        prev_le, prev_count = le, count
    return prev_le


# ------------------------------------------------------------ message accounting
class GapCounter:
    """Counts state messages lost between worker and client: a jump in `step` within one episode.

    The worker numbers each slot's states 1, 2, 3, ... per episode (`step`); the gateway drops the
    oldest state when a slow client's outbox is full. A gap of k steps is k dropped messages; a new
    episode (or a repeat, which never happens on a healthy path) is not a drop.
    """

    def __init__(self) -> None:
        self.episode: int | None = None
        self.step = 0
        self.dropped = 0
        self.received = 0

    def feed(self, episode: int, step: int) -> int:
        """Record one state; returns how many were missing right before it."""
        self.received += 1
        gap = 0
        if episode == self.episode and step > self.step + 1:
            gap = step - self.step - 1
        self.dropped += gap
        if episode != self.episode or step > self.step:
            self.episode, self.step = episode, step
        return gap


def rate_per_s(count: float, seconds: float) -> float:
    return count / seconds if seconds > 0 else NAN


def fmt_ms(s: Summary, digits: int = 1) -> str:
    """'12.3 ± 4.5' for a table cell; 'n/a' without samples."""
    if s.n == 0:
        return "n/a"
    return f"{s.mean:.{digits}f} ± {s.std:.{digits}f}"

"""Read the numbers a run needs out of Prometheus text (the services' /metrics): pure parsing."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from prometheus_client.parser import text_string_to_metric_families

from loadtest.stats import Buckets


@dataclass
class Scrape:
    """Counters (summed over label sets) and histograms (cumulative buckets, summed likewise)."""

    counters: dict[str, float] = field(default_factory=dict)
    buckets: dict[str, Buckets] = field(default_factory=dict)
    sums: dict[str, float] = field(default_factory=dict)

    def counter(self, name: str) -> float:
        return self.counters.get(name, 0.0)


def parse(text: str) -> Scrape:
    """Parse exposition text; counter names are given without `_total`, as the parser names them."""
    out = Scrape()
    for fam in text_string_to_metric_families(text):
        if fam.type in ("counter", "gauge"):
            total = sum(s.value for s in fam.samples if s.name in (fam.name, fam.name + "_total"))
            out.counters[fam.name] = total
        elif fam.type == "histogram":
            acc: dict[float, float] = {}
            for s in fam.samples:
                if s.name == fam.name + "_bucket":
                    le = math.inf if s.labels["le"] in ("+Inf", "inf") else float(s.labels["le"])
                    acc[le] = acc.get(le, 0.0) + s.value
                elif s.name == fam.name + "_sum":
                    out.sums[fam.name] = out.sums.get(fam.name, 0.0) + s.value
            out.buckets[fam.name] = sorted(acc.items())
    return out


def delta(after: Scrape, before: Scrape | None) -> Scrape:
    """What happened between two scrapes of one process (counters and histograms only grow)."""
    if before is None:
        return after
    out = Scrape()
    out.counters = {k: v - before.counters.get(k, 0.0) for k, v in after.counters.items()}
    out.sums = {k: v - before.sums.get(k, 0.0) for k, v in after.sums.items()}
    for name, bks in after.buckets.items():
        prev = dict(before.buckets.get(name, []))
        out.buckets[name] = [(le, c - prev.get(le, 0.0)) for le, c in bks]
    return out

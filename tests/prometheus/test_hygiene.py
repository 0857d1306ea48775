"""Metric hygiene of every Cobalt series, read from the services' own registries: base units, labels
bounded to task and region (plus a bounded kind/code/reason), histogram buckets that resolve 20 Hz."""

from __future__ import annotations

import itertools
from pathlib import Path

from prometheus_client import REGISTRY, Histogram

import cobalt_operator.metrics
import gateway.metrics
import worker.metrics
import worker.robot.metrics
from dataset.journal import SUFFIX as JOURNAL_SUFFIX
from dataset.journal import Journal

MODULES = (gateway.metrics, worker.metrics, worker.robot.metrics, cobalt_operator.metrics)
BOUNDED_LABELS = {"task", "region", "kind", "code", "reason"}
TICK_S = 1 / 20


def cobalt_metrics() -> list[object]:
    return [m for mod in MODULES for m in vars(mod).values() if hasattr(m, "_labelnames")
            and getattr(m, "_name", "").startswith("cobalt_")]


def test_names_carry_base_units_and_labels_are_bounded() -> None:
    found = cobalt_metrics()
    assert len(found) >= 20
    for m in found:
        name, labels = m._name, set(m._labelnames)  # type: ignore[attr-defined]
        assert labels <= BOUNDED_LABELS, (name, labels)  # never user, session, worker id, ...
        assert not any(unit in name for unit in ("_ms", "_milliseconds", "_kb", "_mb", "_percent")), name
        if isinstance(m, Histogram):
            assert name.endswith("_seconds"), name
        if m._type == "counter":  # type: ignore[attr-defined]
            collected = REGISTRY._names_to_collectors
            assert f"{name}_total" in collected, name


def test_tick_buckets_resolve_a_20_hz_budget() -> None:
    bounds = list(worker.metrics.TICK_SECONDS._upper_bounds)
    assert TICK_S in bounds  # "within budget" is a bucket edge
    below = [b for b in bounds if 0.01 <= b < TICK_S]
    assert len(below) >= 4  # 10, 15, 20, 30, 40 ms: how close to the budget ticks run
    assert any(TICK_S < b <= 2 * TICK_S for b in bounds)  # how far over it


def test_latency_buckets_resolve_one_tick_period() -> None:
    bounds = gateway.metrics.LATENCY._upper_bounds
    steps = [b - a for a, b in itertools.pairwise(bounds) if b <= 0.2]
    assert max(steps) <= TICK_S + 1e-9  # up to 200 ms, a round trip is placed within one tick period


def test_waiting_journals_are_counted_at_each_scrape(tmp_path: Path) -> None:
    labels = ("hygiene-task", "hygiene-region")
    worker.metrics.prepare(labels, tmp_path)

    def scraped() -> float | None:
        return REGISTRY.get_sample_value(
            "cobalt_worker_journals_waiting", {"task": labels[0], "region": labels[1]}
        )

    live = Journal(tmp_path, task="lift", session="live")  # an open episode: its writer holds the lock
    assert scraped() == 0
    (tmp_path / f"dead{JOURNAL_SUFFIX}").write_bytes(b"")  # a dead worker's journal: nobody holds it
    (tmp_path / "demo.hdf5").write_bytes(b"")  # not a journal
    assert scraped() == 1
    live.close()  # its episode ended but it was not written out (storage failing)
    assert scraped() == 2
    live.path.unlink()  # written out as a demo
    assert scraped() == 1
    # A worker that does not record still has the series, at 0.
    worker.metrics.prepare(("hygiene-task", "no-recording"), None)
    assert REGISTRY.get_sample_value(
        "cobalt_worker_journals_waiting", {"task": "hygiene-task", "region": "no-recording"}
    ) == 0

"""A `cobalt up`-style platform under a real Prometheus, for loadtests whose metrics are then queried.

Redis and one gateway (loadtest.platform.LocalPlatform), the workers that the local autoscaler
(cobalt_operator.local, the policy `cobalt up` runs) starts through the platform, the autoscaler's
own series served from this process, and a LocalPrometheus scraping all of them each second with the
chart's alerting rules loaded. Used by the Prometheus test tier (tests/prometheus) and by
benchmarks/bench_prometheus.py (the plot in docs/operations.md).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any
from urllib.parse import urlparse

import redis
from prometheus_client import CollectorRegistry, start_http_server
from prometheus_client.metrics_core import Metric
from prometheus_client.registry import Collector

from cobalt.monitor import LocalPrometheus
from cobalt_operator import metrics as operator_metrics
from cobalt_operator.local import LocalWorkerPool
from loadtest.platform import LocalPlatform
from loadtest.runner import RunOptions, run_load
from protocol.keys import PoolKeys
from protocol.local import free_port


class _OnePool(Collector):
    """The operator's series of one pool only: this process may hold other pools' series (a test
    suite drives other operators in the same process), and they are not this platform's."""

    def __init__(self, task: str, region: str) -> None:
        self.task, self.region = task, region

    def collect(self) -> Iterator[Metric]:
        for collector in operator_metrics.COLLECTORS:
            for family in collector.collect():  # fresh objects on each call
                family.samples = [
                    s for s in family.samples
                    if s.labels.get("task") == self.task and s.labels.get("region") == self.region
                ]
                yield family


class PromStack:
    """start(); run(clients, duration) as often as wanted (documents in .runs); stop()."""

    def __init__(self, task: str, region: str, workers: int, slots: int, rate_hz: float = 10.0) -> None:
        self.task, self.region, self.workers, self.slots, self.rate_hz = task, region, workers, slots, rate_hz
        self.platform = LocalPlatform(workers=0, slots=slots, threads=1, task=task, region=region)
        self.prom = LocalPrometheus(interval_s=1.0)
        self.stop_event = threading.Event()
        self.runs: dict[int, dict[str, Any]] = {}
        self.series: dict[int, int] = {}  # cobalt_* series after the run of that many clients
        self.series_sets: dict[int, set[str]] = {}  # the same, as label strings (instance dropped)
        self.windows: dict[int, tuple[float, float]] = {}
        self.thread: threading.Thread | None = None
        self.pool: LocalWorkerPool | None = None
        self.errors: list[BaseException] = []

    def start(self, timeout: float = 120.0) -> PromStack:
        self.platform.start()
        self.prom.start()
        op_port = free_port()
        registry = CollectorRegistry(auto_describe=True)
        registry.register(_OnePool(self.task, self.region))
        start_http_server(op_port, addr="127.0.0.1", registry=registry)
        self.prom.set_targets("operator", [f"127.0.0.1:{op_port}"])
        self.prom.set_targets("gateway", [f"127.0.0.1:{self.platform.gateway_port}"])
        self.pool = LocalWorkerPool(
            PoolKeys(self.task, self.region),
            redis.Redis.from_url(self.platform.redis_url),
            self.platform.spawn_worker,
            slots_per_worker=self.slots,
            min_workers=self.workers,
            max_workers=self.workers,
            scale_down_delay_s=600.0,
        )
        self.thread = threading.Thread(target=self._autoscale, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + timeout
        want = {"gateway": 1, "worker": self.workers, "operator": 1}
        while self.prom.targets_up() != want:
            if time.monotonic() > deadline or self.errors:
                raise RuntimeError(f"targets {self.prom.targets_up()}; {self.errors}; {self.prom.log_tail()}")
            time.sleep(0.5)
        time.sleep(3)  # a few idle scrapes before the load
        return self

    def _autoscale(self) -> None:
        """What `cobalt up`'s loop does: one policy step a second, and the worker targets kept current."""
        assert self.pool is not None
        while not self.stop_event.is_set():
            try:
                self.pool.tick(time.monotonic())
                alive = [s for s in self.platform.by_prefix("worker-") if s.proc.poll() is None]
                self.prom.set_targets("worker", [urlparse(s.metrics_url).netloc for s in alive])
            except Exception as exc:  # kept for the caller, never swallowed
                self.errors.append(exc)
            self.stop_event.wait(0.5)

    def run(self, clients: int, duration: float) -> dict[str, Any]:
        """One loadtest; afterwards the number of cobalt_* series Prometheus holds is in .series."""
        opts = RunOptions(
            clients=clients, task=self.task, region=self.region, duration=duration, rate=self.rate_hz,
            workers=self.workers, slots=self.slots, threads=1, progress=False, mode="mixed",
        )
        t0 = time.time()
        self.runs[clients] = run_load(opts, platform=self.platform)
        self.windows[clients] = (t0, time.time())
        self.prom.wait_scraped_after(self.windows[clients][1])  # the last samples are scraped
        # Every series with a sample during the run (the series API, not an instant query: a scrape of
        # a busy worker that timed out must not make its series look gone).
        found = self.prom.api("series", **{"match[]": '{__name__=~"cobalt_.+"}', "start": f"{t0:.3f}",
                                           "end": f"{time.time():.3f}"})
        self.series[clients] = len(found)
        self.series_sets[clients] = {
            ",".join(f"{k}={v}" for k, v in sorted(labels.items()) if k != "instance") for labels in found
        }
        return self.runs[clients]

    def stop(self) -> None:
        self.stop_event.set()
        if self.thread is not None:
            self.thread.join(5)
        self.platform.stop()
        self.prom.stop()

"""A local Prometheus (Debian's `prometheus` binary) scraping a `cobalt up`-style platform on loopback.

Its own config, data directory and free port; scrape targets come from file-based discovery (one
JSON file per job: gateway, worker, operator), so workers that the local autoscaler starts and stops
appear and disappear without a restart. The chart's alerting rules are loaded, so /alerts shows them.
Used by `cobalt up --prometheus` and by the Prometheus test tier (tests/prometheus).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import subprocess
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterable
from datetime import datetime
from pathlib import Path
from typing import Any

from protocol.local import free_port

ROOT = Path(__file__).resolve().parent.parent
RULES = ROOT / "charts" / "cobalt" / "files" / "alerts.yaml"
JOBS = ("gateway", "worker", "operator")


class PrometheusError(RuntimeError):
    """Prometheus could not start, or answered a query with an error."""


def config_text(targets_dir: Path, rules: Path | None, interval_s: float) -> str:
    """prometheus.yml for loopback scraping (JSON is valid YAML). Pure."""
    doc: dict[str, Any] = {
        "global": {"scrape_interval": f"{interval_s:g}s", "evaluation_interval": f"{interval_s:g}s"},
        "rule_files": [str(rules)] if rules is not None else [],
        "scrape_configs": [
            {
                "job_name": job,
                "file_sd_configs": [{"files": [str(targets_dir / f"{job}.json")], "refresh_interval": "1s"}],
            }
            for job in JOBS
        ],
    }
    return json.dumps(doc, indent=2)


class LocalPrometheus:
    """One prometheus process; `set_targets` any time, `query` its HTTP API, `stop` removes its data."""

    def __init__(self, interval_s: float = 1.0, rules: Path | None = RULES, host: str = "127.0.0.1") -> None:
        self.interval_s = interval_s
        self.rules = rules
        self.host = host
        self.port = 0
        self.dir = Path()
        self.proc: subprocess.Popen[bytes] | None = None
        self._targets: dict[str, tuple[str, ...]] = {}

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def start(self, timeout: float = 30.0) -> LocalPrometheus:
        exe = shutil.which("prometheus")
        if exe is None:
            raise PrometheusError("no prometheus binary: apt-get install prometheus (or make system-deps)")
        self.dir = Path(tempfile.mkdtemp(prefix="cobalt-prometheus-"))
        (self.dir / "targets").mkdir()
        for job in JOBS:
            self.set_targets(job, ())
        config = self.dir / "prometheus.yml"
        config.write_text(config_text(self.dir / "targets", self.rules, self.interval_s))
        self.port = free_port()
        argv = [
            exe,
            f"--config.file={config}",
            f"--storage.tsdb.path={self.dir / 'data'}",
            f"--web.listen-address={self.host}:{self.port}",
            "--storage.tsdb.retention.time=1d",
            "--log.level=warn",
        ]
        with (self.dir / "prometheus.log").open("wb") as log:
            self.proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise PrometheusError(f"prometheus exited: {self.log_tail()}")
            with contextlib.suppress(OSError), urllib.request.urlopen(f"{self.url}/-/ready", timeout=1) as r:
                if r.status == 200:
                    return self
            time.sleep(0.2)
        self.stop()
        raise PrometheusError(f"prometheus was not ready within {timeout:.0f} s")

    def log_tail(self, n: int = 2000) -> str:
        with contextlib.suppress(OSError):
            return (self.dir / "prometheus.log").read_text(errors="replace")[-n:]
        return ""

    def set_targets(self, job: str, addresses: Iterable[str]) -> None:
        """Scrape exactly these host:port for `job` (written atomically; Prometheus re-reads in ~1 s)."""
        addrs = tuple(sorted(addresses))
        if self._targets.get(job) == addrs:
            return
        path = self.dir / "targets" / f"{job}.json"
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps([{"targets": list(addrs), "labels": {}}]))
        os.replace(tmp, path)
        self._targets[job] = addrs

    def api(self, path: str, **params: str) -> Any:
        url = f"{self.url}/api/v1/{path}?{urllib.parse.urlencode(params)}"
        try:
            with urllib.request.urlopen(url, timeout=10) as resp:
                body = json.load(resp)
        except urllib.error.HTTPError as exc:
            body = json.load(exc)
        if body.get("status") != "success":
            raise PrometheusError(f"{path} {params}: {body.get('error', body)}")
        return body["data"]

    def query(self, expr: str, at: float | None = None) -> list[dict[str, Any]]:
        """An instant query: [{'metric': {labels}, 'value': float}], at `at` (Unix s) or now."""
        params = {"query": expr} | ({"time": f"{at:.3f}"} if at is not None else {})
        data = self.api("query", **params)
        return [{"metric": r["metric"], "value": float(r["value"][1])} for r in data["result"]]

    def query_range(self, expr: str, start: float, end: float, step: float) -> list[dict[str, Any]]:
        """[{'metric': {labels}, 'values': [(t, v), ...]}]"""
        data = self.api("query_range", query=expr, start=f"{start:.3f}", end=f"{end:.3f}", step=f"{step:g}")
        return [
            {"metric": r["metric"], "values": [(float(t), float(v)) for t, v in r["values"]]}
            for r in data["result"]
        ]

    def targets_up(self) -> dict[str, int]:
        """job -> number of targets whose last scrape succeeded."""
        up: dict[str, int] = {}
        for t in self.api("targets")["activeTargets"]:
            job = t["labels"]["job"]
            up[job] = up.get(job, 0) + (t["health"] == "up")
        return up

    def wait_scraped_after(self, t: float, timeout: float = 30.0) -> None:
        """Return once every active target has been scraped after `t` (Unix s), and every rule group
        evaluated after those scrapes: a query up to `t` then sees all the samples there will be."""
        deadline = time.monotonic() + timeout
        last_scrape = 0.0
        while time.monotonic() < deadline:
            scrapes = [_unix(x["lastScrape"]) for x in self.api("targets")["activeTargets"]]
            if scrapes and min(scrapes) > t:
                last_scrape = max(last_scrape, *scrapes)
                if all(_unix(g["lastEvaluation"]) > last_scrape for g in self.api("rules")["groups"]):
                    return
            time.sleep(0.1)
        raise PrometheusError(f"not every target scraped and rule evaluated after {t:.3f} in {timeout:.0f} s")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None
        if self.dir != Path() and not os.environ.get("COBALT_KEEP_PROMETHEUS"):
            shutil.rmtree(self.dir, ignore_errors=True)

    def __enter__(self) -> LocalPrometheus:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _unix(stamp: str) -> float:
    """Prometheus' RFC 3339 time ("2026-01-02T03:04:05.123456789Z", nanoseconds) as Unix seconds."""
    match = re.fullmatch(r"([^.Z+]+)(?:\.(\d+))?(Z|[+-]\d\d:\d\d)", stamp)
    if match is None:
        raise PrometheusError(f"not a Prometheus time: {stamp!r}")
    whole = datetime.fromisoformat(match.group(1) + match.group(3).replace("Z", "+00:00"))
    return whole.timestamp() + float(f"0.{match.group(2) or 0}")


class UpMonitor:
    """`cobalt up --prometheus`: workers get a /metrics port, this process serves the local autoscaler's
    series, and a LocalPrometheus scrapes them all plus the gateway. Call `sync()` after each
    autoscaling step so stopped workers leave the targets and new ones join."""

    def __init__(self, interval_s: float = 5.0) -> None:
        self.prom = LocalPrometheus(interval_s=interval_s)
        self._workers: list[tuple[subprocess.Popen[bytes], int]] = []

    @property
    def url(self) -> str:
        return self.prom.url

    def start(self, gateway: str) -> UpMonitor:
        from cobalt_operator import metrics as operator_metrics

        try:
            self.prom.start()
        except PrometheusError as exc:
            raise SystemExit(f"cobalt up --prometheus: {exc}") from None
        op_port = free_port()
        operator_metrics.serve(op_port)
        self.prom.set_targets("operator", [f"127.0.0.1:{op_port}"])
        self.prom.set_targets("gateway", [gateway])
        self.sync()
        return self

    def spawn_worker(self, argv: list[str], env: dict[str, str]) -> subprocess.Popen[bytes]:
        port = free_port()
        proc = subprocess.Popen([*argv, "--metrics-port", str(port)], env=env, start_new_session=True)
        self._workers.append((proc, port))
        return proc

    def sync(self) -> None:
        self._workers = [(p, port) for p, port in self._workers if p.poll() is None]
        if self.prom.proc is not None:
            self.prom.set_targets("worker", [f"127.0.0.1:{port}" for _, port in self._workers])

    def stop(self) -> None:
        self.prom.stop()

"""Dashboard panels drawn from what a real Prometheus scraped during a loadtest (docs/operations.md).

    .venv/bin/python -m benchmarks.bench_prometheus [--out docs/bench/prometheus_panels.png]

A `cobalt up`-style platform (cobalt.promstack: 2 workers x 16 slots of lift, the local autoscaler,
Prometheus scraping every second) takes 4, then 16, then 4 clients; then the dashboard's own
expressions are asked over the whole run (query_range, 1 s step) and plotted. The quantile panels use
a 15 s range instead of the dashboard's 5 min, so a one-minute run shows its steps. Prints the values
the loadtest itself reported next to Prometheus's, for the table in docs/operations.md.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from cobalt.promstack import PromStack

ROOT = Path(__file__).resolve().parent.parent
DASHBOARD = ROOT / "charts" / "cobalt" / "files" / "dashboard.json"


def panel_exprs() -> dict[str, list[tuple[str, str]]]:
    doc = json.loads(DASHBOARD.read_text())
    out: dict[str, list[tuple[str, str]]] = {}
    for p in doc["panels"]:
        for t in p.get("targets", []):
            expr = t["expr"].replace("$task", "lift").replace("$region", "local")
            expr = expr.replace("$__rate_interval", "10s").replace("[5m]", "[15s]")
            out.setdefault(p["title"], []).append((t.get("legendFormat", ""), expr))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "prometheus_panels.png"))
    args = ap.parse_args()
    os.environ.setdefault("COBALT_PHYSICS_TIMESTEP", "0.01")
    stack = PromStack("lift", "local", workers=2, slots=16).start()
    try:
        t0 = time.time()
        docs, series = [], []
        for n in (4, 16, 4):
            docs.append(stack.run(n, duration=18.0))
            series.append(stack.series[n])
        t1 = time.time()
        exprs = panel_exprs()
        wanted = ["Live sessions", "Slots used", "Worker tick time (p50 / p99)",
                  "End-to-end latency (p50 / p95 / p99)"]
        fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True)
        for ax, title in zip(axes.flat, wanted, strict=True):
            for legend, expr in exprs[title]:
                for s in stack.prom.query_range(expr, t0, t1, 1.0):
                    ts = [t - t0 for t, _ in s["values"]]
                    scale = 1e3 if "seconds" in expr else 1.0
                    label = legend.replace("{{task}}", s["metric"].get("task", "")).replace(
                        "{{region}}", s["metric"].get("region", ""))
                    ax.plot(ts, [v * scale for _, v in s["values"]], label=label)
            ax.set_title(title + (" [ms]" if "time" in title or "latency" in title else ""), fontsize=10)
            ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
        for ax in axes[1]:
            ax.set_xlabel("seconds since the first loadtest started")
        fig.suptitle("Cobalt dashboard panels from Prometheus, loadtest 4 -> 16 -> 4 clients "
                     f"({time.strftime('%Y-%m-%d', time.gmtime())}, shared 2-core machine)", fontsize=11)
        fig.tight_layout()
        fig.savefig(args.out, dpi=90)
        print(f"wrote {args.out}")
        print("| clients | loadtest tick p50 ms | Prometheus tick p50 ms | loadtest round trip p50 ms | "
              "Prometheus command_rtt p50 ms | series |")
        print("|---|---|---|---|---|---|")
        for doc, count in zip(docs, series, strict=True):
            start, end = doc["window_t"]
            rng = f"[{end - start:.0f}s]"
            tick = stack.prom.query(
                "histogram_quantile(0.5, sum by (le) (rate(cobalt_worker_tick_seconds_bucket" + rng + ")))",
                at=end)
            latency = "cobalt_gateway_latency_seconds_bucket"
            rtt = stack.prom.query(f"histogram_quantile(0.5, sum by (le) (rate({latency}{rng})))", at=end)
            e2e = doc["latency_ms"]["e2e_ms"]["p50"]
            tick_ms = doc["worker"]["tick_p50_ms"]
            print(f"| {doc['clients']['n']} | {tick_ms:.2f} | {tick[0]['value'] * 1e3:.2f} | "
                  f"{e2e:.1f} | {rtt[0]['value'] * 1e3:.1f} | {count} |")
    finally:
        stack.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

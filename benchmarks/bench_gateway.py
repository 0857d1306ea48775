"""Gateway CPU per client and command→state latency: a baseline gateway (a git ref) beside this tree's.

Each point is one `loadtest run` (real Redis, workers, gateway, synthetic clients) with either the
baseline gateway (its `gateway/` and `protocol/` from `git archive REF`, run from that folder) or the
working tree's; the workers and clients are this tree's in both. Points run interleaved, the order
flipping every round, so both gateways see the same load of a shared machine.

Gateway CPU is /proc utime+stime over the measurement window. On a loaded machine the workers can
tick slower than 20 Hz, and fewer states means less gateway work; "at 20 Hz" scales the state half
of the gateway's messages to 20 states per client per second (an estimate; commands arrive at 20 Hz
either way), so points with different tick rates compare.

    python -m benchmarks.bench_gateway --base main --clients 24,64,256 --plot docs/bench_gateway.png
"""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path
from typing import Any

from loadtest.runner import RunOptions, run_load


def extract(ref: str, into: Path, paths: tuple[str, ...] = ("gateway", "protocol"),
            probe: str = "gateway.bus") -> Path:
    """`paths` of a git ref (all of it when empty) in a folder of their own; `probe`, a module of
    the baseline, must import from there (the baseline must really be the one that runs)."""
    tar = subprocess.run(["git", "archive", ref, *paths], capture_output=True, check=True).stdout
    with tarfile.open(fileobj=io.BytesIO(tar)) as tf:
        tf.extractall(into, filter="data")
    code = f"import {probe}; print({probe}.__file__)"
    where = subprocess.run([sys.executable, "-c", code], cwd=into, capture_output=True, text=True,
                           check=True).stdout.strip()
    if not where.startswith(str(into)):
        raise SystemExit(f"the baseline {probe} resolves to {where}, not under {into}")
    return into


def point(label: str, clients: int, duration: float, source: str, rate: float) -> dict[str, Any]:
    doc = run_load(
        RunOptions(clients=clients, duration=duration, rate=rate, progress=False, gateway_source=source)
    )
    cores = doc.get("cost", {}).get("window", {}).get("cores", {})
    served = max(doc["clients"]["served"], 1)
    ticks, window = doc["worker"].get("ticks") or 0.0, doc["window_s"]
    workers = doc["config"]["workers"]
    state_hz = ticks / workers / window if window else 0.0  # states per client per second
    gw = cores.get("gateway", 0.0) * 1000 / served
    # Messages per client-second: `rate` commands in, `state_hz` states out; scale states to `rate`.
    at_rate = gw * (2 * rate) / (rate + state_hz) if state_hz else None
    e2e = doc["latency_ms"]["e2e_ms"]
    return {
        "label": label,
        "clients": clients,
        "served": doc["clients"]["served"],
        "gateway_mcores_per_client": gw,
        "gateway_mcores_per_client_at_rate": at_rate,
        "state_hz": state_hz,
        "tick_p50_ms": doc["worker"].get("tick_p50_ms"),
        "e2e_p50_ms": e2e.get("p50"),
        "e2e_p95_ms": e2e.get("p95"),
        "c2g_p50_ms": doc["latency_ms"]["c2g_ms"].get("p50"),
        "overhead": (doc.get("cpu_per_session") or {}).get("overhead"),
        "dropped": doc["messages"]["dropped"],
    }


def fmt(x: float | None, spec: str = ".2f") -> str:
    return "n/a" if x is None else format(x, spec)


def markdown(rows: list[dict[str, Any]], base: str, cmd: str) -> str:
    lines = [
        f"`{cmd}` ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; baseline = `{base}`)",
        "",
        "| gateway | clients | served | gateway mcores/client | at 20 Hz | states/s/client | tick p50 ms "
        "| e2e p50 ms | e2e p95 ms | c2g p50 ms |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(rows, key=lambda r: (r["clients"], r["label"] != "base")):
        lines.append(
            f"| {r['label']} | {r['clients']} | {r['served']} | {fmt(r['gateway_mcores_per_client'])} "
            f"| {fmt(r['gateway_mcores_per_client_at_rate'])} | {fmt(r['state_hz'], '.1f')} "
            f"| {fmt(r['tick_p50_ms'], '.1f')} | {fmt(r['e2e_p50_ms'], '.1f')} "
            f"| {fmt(r['e2e_p95_ms'], '.1f')} | {fmt(r['c2g_p50_ms'], '.1f')} |"
        )
    return "\n".join(lines) + "\n"


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = sorted({r["clients"] for r in rows})
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for i, label in enumerate(("base", "new")):
        vals = []
        for n in sizes:
            got = [
                r["gateway_mcores_per_client_at_rate"] or 0
                for r in rows
                if r["clients"] == n and r["label"] == label
            ]
            vals.append(sum(got) / len(got) if got else 0)
        ax.bar([j + i * 0.4 for j in range(len(sizes))], vals, 0.4, label=label)
    ax.set_xticks([j + 0.2 for j in range(len(sizes))], [str(n) for n in sizes])
    ax.set_xlabel("clients")
    ax.set_ylabel("gateway mcores / client (at 20 Hz)")
    ax.set_title("gateway CPU per client: baseline vs this tree")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", default="main", help="git ref of the baseline gateway")
    ap.add_argument("--clients", default="24,64,256")
    ap.add_argument("--duration", type=float, default=15.0, help="seconds per point")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--rate", type=float, default=20.0)
    ap.add_argument(
        "--physics-timestep",
        type=float,
        default=0.01,
        help="worker physics step, s (10 ms x 5: light physics leaves the cores to the gateway)",
    )
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--plot", help="PNG of gateway mcores per client")
    args = ap.parse_args(argv)
    sizes = [int(x) for x in args.clients.split(",")]
    if args.physics_timestep:  # the workers read it (as under `loadtest --physics-timestep`)
        os.environ["COBALT_PHYSICS_TIMESTEP"] = str(args.physics_timestep)
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench-gateway-") as tmp:
        base = str(extract(args.base, Path(tmp)))
        for rnd in range(args.rounds):
            for n in sizes:
                order = [("base", base), ("new", "")]
                for label, source in order if (rnd + n) % 2 == 0 else order[::-1]:
                    t0 = time.time()
                    rows.append(point(label, n, args.duration, source, args.rate))
                    r = rows[-1]
                    print(
                        f"[{label} {n}] gateway {fmt(r['gateway_mcores_per_client'])} mcores/client "
                        f"({fmt(r['gateway_mcores_per_client_at_rate'])} at {args.rate:g} Hz), e2e p50 "
                        f"{fmt(r['e2e_p50_ms'], '.1f')} ms, {time.time() - t0:.0f} s",
                        file=sys.stderr,
                        flush=True,
                    )
    cmd = "python -m benchmarks.bench_gateway " + " ".join(argv if argv is not None else sys.argv[1:])
    print(markdown(rows, args.base, cmd))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    if args.plot:
        plot(rows, Path(args.plot))
    return 0


if __name__ == "__main__":
    sys.exit(main())

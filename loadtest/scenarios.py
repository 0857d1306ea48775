"""The `scaling`, `cost` and `plan` commands: sequences of runs, and their tables.

`meets` (the 20 Hz criterion) and `StepSearch` (stepping the session count up) are pure.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from loadtest import model, report
from loadtest.platform import PlatformStartError
from loadtest.report import Criterion, meets
from loadtest.runner import RunOptions, run_load


@dataclass
class StepSearch:
    """Double the count while it passes, then bisect between the last pass and the first failure."""

    start: int
    maximum: int
    resolution: float = 0.125  # stop when the gap is below this fraction of the best pass (≥ 1)
    best: int = 0
    fail: int | None = None
    tried: list[tuple[int, bool]] = field(default_factory=list)

    def next(self) -> int | None:
        if not self.tried:
            return min(self.start, self.maximum)
        if self.fail is None:
            n = min(self.maximum, max(self.best * 2, self.best + 1))
            return None if n <= self.best else n
        gap = self.fail - self.best
        if gap <= max(1, math.ceil(self.best * self.resolution)):
            return None
        return self.best + gap // 2

    def record(self, n: int, ok: bool) -> None:
        self.tried.append((n, ok))
        if ok:
            self.best = max(self.best, n)
        else:
            self.fail = n if self.fail is None else min(self.fail, n)


def _opts(args: argparse.Namespace, **kw: Any) -> RunOptions:
    base: dict[str, Any] = {
        "task": args.task,
        "region": args.region,
        "rate": args.rate,
        "mode": args.mode,
        "reach": args.reach,
        "threads": args.threads,
        "procs": args.procs,
        "progress": not args.quiet,
        "source": args.source,
    }
    return RunOptions(**{**base, **kw})


# ------------------------------------------------------------ scaling
def cmd_scaling(args: argparse.Namespace, out: Path) -> int:
    users = sorted({int(x) for x in args.users.split(",") if x.strip()})
    docs = []
    for u in users:
        print(f"scaling: {u} user(s) on one worker", flush=True)
        doc = run_load(
            _opts(args, clients=u, workers=1, slots=max(users), duration=args.duration, video=args.video)
        )
        report.write(out / "scaling-runs", f"run-{u}", doc, report.run_markdown(doc))
        docs.append(doc)
    rows = report.scaling_rows(docs)
    md = report.scaling_markdown(rows, args.video)
    doc = {
        "kind": "scaling",
        "video": args.video,
        "rows": rows,
        "published": report.PUBLISHED,
        "physics": docs[0].get("physics") if docs else None,
    }
    files = report.write(out, "scaling", doc, md)
    from loadtest import plots

    files.append(plots.scaling(rows, out / "scaling.png"))
    print(md)
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


# ------------------------------------------------------------ cost
def search(
    make: Callable[[int], RunOptions], s: StepSearch, c: Criterion, out: Path, name: str
) -> dict[str, Any]:
    steps = []
    while (n := s.next()) is not None:
        print(f"cost/{name}: {n} sessions", flush=True)
        try:
            doc = run_load(make(n))
        except PlatformStartError as exc:  # e.g. n worker processes do not fit in memory: not sustained
            why = f"the platform did not start: {str(exc).splitlines()[0]}"
            print(f"cost/{name}: {n} sessions: {exc}", flush=True)
            s.record(n, False)
            steps.append({"sessions": n, "ok": False, "why": why, "error": str(exc), "tick_p50_ms": None,
                          "overrun_fraction": None, "e2e_p95_ms": None, "warnings": []})
            continue
        report.write(out / f"cost-{name}", f"run-{n}", doc, report.run_markdown(doc))
        ok, why = meets(doc, c)
        s.record(n, ok)
        steps.append(
            {
                "sessions": n,
                "ok": ok,
                "why": why,
                "tick_p50_ms": doc["worker"].get("tick_p50_ms"),
                "overrun_fraction": doc["worker"].get("overrun_fraction"),
                "e2e_p95_ms": doc["latency_ms"]["e2e_ms"].get("p95"),
                "warnings": doc["warnings"],
            }
        )
    return {"sustained": s.best, "steps": steps}


def cmd_cost(args: argparse.Namespace, out: Path) -> int:
    crit = Criterion()
    dur = args.duration

    def vec(n: int) -> RunOptions:
        return _opts(args, clients=n, workers=1, slots=n, duration=dur, video=args.video)

    def base(n: int) -> RunOptions:
        return _opts(args, clients=n, per_session_workers=True, duration=dur, video=args.video, threads=1)

    doc: dict[str, Any] = {
        "kind": "cost",
        "criterion": crit.__dict__,
        "price_per_hour": args.gpu_price,
        "demos_per_user_hour": args.demos_per_user_hour,
        "video": args.video,
    }
    for name, make in (("vectorized", vec), ("per-session", base)):
        if name == "per-session" and args.baseline == "none":
            continue
        res = search(make, StepSearch(args.start, args.max_sessions), crit, out, name)
        res["cost_per_1000"] = report.cost_per_1000(
            args.gpu_price, res["sustained"], args.demos_per_user_hour
        )
        doc[name] = res
    v, b = doc.get("vectorized", {}).get("sustained"), doc.get("per-session", {}).get("sustained")
    doc["ratio"] = v / b if v and b else None
    if b and b >= args.max_sessions:
        doc["capped"] = (
            f"both searches hit --max-sessions {args.max_sessions}: raise it; the ratio means nothing yet"
        )
    elif v and v >= args.max_sessions:
        doc["capped"] = (
            f"the vectorized search hit --max-sessions {args.max_sessions}: the ratio is a lower bound"
        )
    md = report.cost_markdown(doc)
    files = report.write(out, "cost", doc, md)
    from loadtest import plots

    files.append(plots.cost(doc, out / "cost.png"))
    print(md)
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


# ------------------------------------------------------------ plan
def plan_markdown(p: dict[str, Any], checks: list[dict[str, Any]]) -> str:
    a, r = p["assumptions"], p["per_region"]
    c = p["costs"]
    lines = [
        f"# loadtest plan: {p['operators']} operators in {p['regions']} region(s), {a['gpu']} nodes",
        "",
        "| per region | value |",
        "|---|---|",
        f"| operators | {p['operators_per_region']} |",
        f"| sessions per worker node | {r['sessions_per_worker_node']} |",
        f"| worker nodes | {r['worker_nodes']} |",
        f"| gateways (1 core each, {r['clients_per_gateway']} clients) | {r['gateways']} |",
        f"| Redis shards ({r['redis_ops_s']:.0f} ops/s, "
        f"{r['redis_bytes_s'] / 1e6:.1f} MB/s) | {r['redis_shards']} |",
        f"| support nodes (gateways + Redis) | {r['support_nodes']} |",
        f"| egress | {r['egress_gbps']:.2f} Gbit/s |",
        "",
        f"Total nodes: {p['nodes_total']}; cost per hour: {_money(p['cost_per_hour'])} (egress "
        f"{_money(p['egress_cost_per_hour'])}); cost per 1,000 demos: {_money(p['cost_per_1000_demos'])}.",
        "",
        "Measured per-session costs (this machine, CPU; from the calibration run):",
        f"- worker: {c['worker_cores_per_session'] * 1000:.1f} mcores/session without video, "
        + (
            f"{c['worker_cores_per_session_video'] * 1000:.1f} with video"
            if c["worker_cores_per_session_video"] is not None
            else "with video not measured"
        )
        + f"; {c['worker_fixed_cores'] * 1000:.1f} mcores fixed per worker process",
        f"- gateway: {c['gateway_cores_per_client'] * 1000:.2f} "
        f"mcores/client (+{c['gateway_fixed_cores'] * 1000:.1f} "
        "fixed)",
        f"- Redis: {c['redis_ops_per_session_s']:.0f} ops/s and "
        f"{c['redis_bytes_per_session_s'] / 1e3:.1f} kB/s per "
        f"session, {c['redis_cores_per_session'] * 1000:.2f} mcores/session",
        f"- egress per session: {c['client_bytes_per_session_s'] / 1e3:.1f} kB/s state (WebSocket) + "
        f"{c['video_bytes_per_session_s'] / 1e3:.1f} kB/s video",
        "",
        "Assumptions (not measured): " + "; ".join(f"{k} = {v}" for k, v in a.items()) + ". Worker nodes run "
        "physics on CPU (MuJoCo) as measured here; a GPU node "
        "renders faster than llvmpipe, so the video cost is "
        "an upper bound there. Gateways are single-threaded Python processes; Redis executes on one thread.",
    ]
    if checks:
        lines += [
            "",
            "Model check on this machine (calibrated on the smallest run, predicted vs measured):",
            "",
            "| clients | quantity | predicted | measured | error |",
            "|---|---|---|---|---|",
        ]
        for ch in checks:
            for k, pred in ch["predicted"].items():
                meas, err = ch["measured"][k], ch["error"][k]
                lines.append(
                    f"| {ch['clients']} | {k} | {pred:.3g} | {meas:.3g} | "
                    f"{'n/a' if err is None else f'{err * 100:+.0f} %'} |"
                )
    return "\n".join(lines) + "\n"


def _money(x: float | None) -> str:
    return "n/a (no --node-price)" if x is None else f"{x:,.2f} $"


def cmd_plan(args: argparse.Namespace, out: Path) -> int:
    import json

    docs: list[dict[str, Any]] = [json.loads(Path(f).read_text()) for f in args.from_runs]
    video_doc = next((d for d in docs if d["config"].get("video")), None)
    docs = [d for d in docs if not d["config"].get("video")]
    if not docs:
        print(f"plan: calibrating with {args.calibrate} clients", flush=True)
        docs = [run_load(_opts(args, clients=args.calibrate, duration=args.duration))]
        report.write(out / "plan-runs", f"run-{args.calibrate}", docs[0], report.run_markdown(docs[0]))
    if video_doc is None and not args.no_video_measure:
        print(f"plan: calibrating video cost with {args.calibrate} clients", flush=True)
        video_doc = run_load(_opts(args, clients=args.calibrate, duration=args.duration, video=True))
        report.write(
            out / "plan-runs", f"run-{args.calibrate}-video", video_doc, report.run_markdown(video_doc)
        )
    calib = min(docs, key=lambda d: d["clients"]["served"])
    costs = model.costs_from_run(calib, video_doc)
    checks = []
    measured_by_n = {d["clients"]["served"]: d for d in docs}
    for n in sorted({int(x) for x in args.validate.split(",") if x.strip()}):
        doc = measured_by_n.get(n)
        if doc is None:
            print(f"plan: validating with {n} clients", flush=True)
            doc = run_load(_opts(args, clients=n, duration=args.duration))
            report.write(out / "plan-runs", f"run-{n}", doc, report.run_markdown(doc))
        pred = model.predict(costs, doc["clients"]["served"], doc["config"]["workers"])
        meas = model.measured(doc)
        checks.append({"clients": n, "predicted": pred, "measured": meas, "error": model.errors(pred, meas)})
    prof = model.GPU_PROFILES[args.gpu]
    a = model.Assumptions(
        gpu=args.gpu,
        node_cores=args.node_cores or prof["node_cores"],
        node_price=args.node_price if args.node_price is not None else prof["node_price"],
        egress_price=args.egress_price,
        demos_per_user_hour=args.demos_per_user_hour,
        video=video_doc is not None,
    )
    p = model.plan(costs, a, args.operators, args.regions)
    md = plan_markdown(p, checks)
    files = report.write(out, "plan", {"kind": "plan", **p, "checks": checks}, md)
    print(md)
    print("wrote " + ", ".join(str(f) for f in files))
    return 0

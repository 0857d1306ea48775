"""`loadtest`: synthetic operators against a Cobalt platform, and the scaling, cost and plan tables."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from loadtest import report


def _out(arg: str | None) -> Path:
    return Path(arg) if arg else Path("loadtest-results") / time.strftime("%Y%m%d-%H%M%S")


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", default="lift")
    p.add_argument("--region", default="local")
    p.add_argument("--rate", type=float, default=20.0, help="command rate per client, Hz (jittered)")
    p.add_argument("--mode", choices=("pose", "twist", "mixed"), default="mixed")
    p.add_argument("--reach", choices=("object", "random"), default="object",
                   help="where synthetic operators reach: the task's first object (grasp and lift it, as an "
                        "operator does) or a random point near the start (no contact)")
    p.add_argument("--threads", type=int, default=2, help="physics threads per worker")
    p.add_argument("--procs", type=int, default=0, help="client processes (0: auto by clients and cores)")
    p.add_argument("--out", help="results folder (default loadtest-results/<timestamp>)")
    p.add_argument("--quiet", action="store_true", help="no live progress line")
    p.add_argument("--source", default="",
                   help="run the gateway and workers from this checkout (e.g. `git worktree add DIR REV`): "
                        "a before/after on one machine, with this tree's clients and report")
    p.add_argument("--physics-timestep", type=float, default=0.0,
                   help="worker physics step in s (substeps follow; 0: the task's own, 2 ms for lift)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="loadtest", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="drive N synthetic clients and report latency, ticks, memory, messages")
    r.add_argument("--clients", type=int, required=True)
    r.add_argument("--url", default="", help="ws://HOST:PORT/ws of a running gateway (default: start one)")
    r.add_argument("--redis", default="", help="with --url: its Redis, for frames and pool status")
    r.add_argument("--duration", type=float, default=30.0)
    r.add_argument("--video", action="store_true", help="workers render+encode; frame latency from Redis")
    r.add_argument("--video-size", default="128")
    r.add_argument("--workers", type=int, default=0, help="0: ceil(clients / slots)")
    r.add_argument("--slots", type=int, default=0, help="slots per worker (0: min(clients, 64))")
    r.add_argument("--churn", type=float, default=0.0, help="chance to leave and rejoin after each episode")
    r.add_argument("--chaos", nargs="?", const="worker", default="", choices=("worker", "redis"),
                   help="mid-run: SIGKILL worker 0 (default) or restart Redis; report loss and recovery")
    r.add_argument("--record", action="store_true", help="workers record demonstrations (default off)")
    r.add_argument("--plot", action="store_true", help="also write a PNG bar chart of latency percentiles")
    r.add_argument("--profile", action="store_true",
                   help="py-spy gateway and workers over the window (bench extra); top frames in the report")
    _common(r)
    s = sub.add_parser("scaling", help="one worker, growing users: the published table form")
    s.add_argument("--users", default="1,2,4,8,16")
    s.add_argument("--duration", type=float, default=15.0, help="seconds per point")
    s.add_argument("--video", action="store_true")
    _common(s)
    c = sub.add_parser("cost", help="cost per 1,000 demos: vectorized vs one process per session")
    c.add_argument("--gpu-price", type=float, default=0.92, help="$ per machine-hour (both architectures)")
    c.add_argument("--demos-per-user-hour", type=float, default=120.0)
    c.add_argument("--baseline", choices=("per-session", "none"), default="per-session")
    c.add_argument("--duration", type=float, default=12.0, help="seconds per step")
    c.add_argument("--start", type=int, default=2, help="first session count")
    c.add_argument("--max-sessions", type=int, default=256, help="stop stepping up here")
    c.add_argument("--video", action="store_true")
    _common(c)
    p = sub.add_parser("plan", help="capacity model: the cluster N operators need, checked at small scale")
    p.add_argument("--operators", type=int, default=10_000)
    p.add_argument("--gpu", choices=("t4", "h100"), default="t4")
    p.add_argument("--regions", type=int, default=3)
    p.add_argument(
        "--from",
        dest="from_runs",
        nargs="*",
        default=[],
        help="run.json files to calibrate from (default: measure now)",
    )
    p.add_argument("--calibrate", type=int, default=16, help="clients of the calibration run(s)")
    p.add_argument("--validate", default="16,64", help="client counts to predict and then measure")
    p.add_argument("--duration", type=float, default=12.0)
    p.add_argument("--node-price", type=float, default=None, help="$ per node-hour (default by --gpu)")
    p.add_argument("--node-cores", type=int, default=None, help="CPU cores per node (default by --gpu)")
    p.add_argument("--demos-per-user-hour", type=float, default=120.0)
    p.add_argument("--egress-price", type=float, default=0.09, help="$ per GB to the internet (assumed)")
    p.add_argument("--no-video-measure", action="store_true", help="skip the --video calibration run")
    _common(p)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.physics_timestep:  # workers read it (and the report states it)
        os.environ["COBALT_PHYSICS_TIMESTEP"] = str(args.physics_timestep)
    out = _out(args.out)
    if args.cmd == "run":
        return cmd_run(args, out)
    from loadtest import scenarios

    return {"scaling": scenarios.cmd_scaling, "cost": scenarios.cmd_cost, "plan": scenarios.cmd_plan}[
        args.cmd
    ](args, out)


def cmd_run(args: argparse.Namespace, out: Path) -> int:
    from loadtest.runner import RunOptions, run_load

    opts = RunOptions(
        clients=args.clients,
        url=args.url,
        redis_url=args.redis,
        task=args.task,
        region=args.region,
        duration=args.duration,
        rate=args.rate,
        video=args.video,
        video_size=args.video_size,
        workers=args.workers,
        slots=args.slots,
        threads=args.threads,
        churn=args.churn,
        mode=args.mode,
        reach=args.reach,
        procs=args.procs,
        chaos=args.chaos,
        record=args.record,
        progress=not args.quiet,
        profile=str(out) if args.profile else "",
        source=args.source,
    )
    if args.url and args.profile:
        raise SystemExit("--profile needs the local platform (py-spy attaches to the processes it started)")
    if args.url and args.chaos:
        raise SystemExit("--chaos needs the local platform (it kills a worker process it started)")
    doc = run_load(opts)
    md = report.run_markdown(doc)
    files = report.write(out, "run", doc, md)
    if args.plot:
        from loadtest import plots

        files.append(plots.latency_percentiles(doc, out / "run-latency.png"))
    print(md)
    print("wrote " + ", ".join(str(f) for f in files))
    return 0 if doc["clients"]["served"] >= min(opts.clients, doc["config"]["capacity"]) else 1


if __name__ == "__main__":
    sys.exit(main())

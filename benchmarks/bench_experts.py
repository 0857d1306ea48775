"""Every task's scripted expert through the real gateway and worker: 20 seeded episodes per task.

Per task a worker of `--sessions` slots (`COBALT_RESET_SEED=0`: slot s resets for the k-th time
with seed 1000 s + k - 1, so a run is repeatable) joins one gateway; `--sessions` WebSocket clients
(`worker.experts.ws.GatewayClient`, the client protocol an operator's browser speaks) share the
task's `--seeds` episodes, and `--parallel` tasks run at once (longest first). Recording is on: once
every episode is over, `--replay` demos per task are read from the HDF5 files and re-simulated
(`worker.replay`).

Per task: successes (the worker's `episode_end.success`), median steps, sub-goals in order (every
episode's `stage` starts at 0 and never goes back, every success reached every sub-goal; the
recorded `obs/subgoal_stage` likewise), replay exact (every replayed demo's divergence is 0), and
the wire's lag (commands in flight when a state arrived, median / max ticks). Writes a PNG
(`--plot`).

    python -m benchmarks.bench_experts                      # ~5 min on the shared 2-core machine
    python -m benchmarks.bench_experts --tasks lift,stack --seeds 4
"""

from __future__ import annotations

import argparse
import asyncio
import datetime
import glob
import json
import os
import shutil
import statistics
import sys
import time
import urllib.request
from dataclasses import dataclass, field

os.environ.setdefault("MUJOCO_GL", "egl")

import h5py
import numpy as np

from tests.conftest import RedisServer
from tests.integration.conftest import Platform, make_platform, wait_for
from worker.experts.ws import EpisodeResult, GatewayClient
from worker.replay import Replayer
from worker.tasks import get_task

# issue 14's tasks (the curriculum's calib_* / eval_* have experts too: --tasks names them)
SUITE = ["lift", "stack", "cleanup", "mug_cleanup", "coffee", "pour", "assembly", "kitchen"]
# in-process mean episode lengths (docs/benchmarks.md, bench_tasks): the scheduling order
LENGTH = {"kitchen": 584, "mug_cleanup": 344, "assembly": 311, "coffee": 275, "stack": 217, "pour": 208}


@dataclass
class TaskRun:
    name: str
    subgoals: int
    results: list[EpisodeResult] = field(default_factory=list)
    replayed: int = 0
    replay_exact: int = 0
    recorded_in_order: bool = True
    wall_s: float = 0.0

    @property
    def successes(self) -> int:
        return sum(r.success for r in self.results)

    @property
    def in_order(self) -> bool:
        ok = all(r.stages and r.stages[0] == 0 and r.stages == sorted(r.stages) for r in self.results)
        done = all(r.stages[-1] == self.subgoals for r in self.results if r.success)
        return ok and done and self.recorded_in_order

    def lag(self) -> tuple[float, int]:
        lags = [x for r in self.results for x in r.lags[1:]]  # the first state precedes any command
        return (statistics.median(lags), max(lags)) if lags else (float("nan"), 0)


async def run_task(plat: Platform, name: str, seeds: int, sessions: int, max_steps: int) -> TaskRun:
    task = get_task(name)
    assert task.expert is not None, f"{name} has no expert"
    run = TaskRun(name, len(task.subgoals))
    t0 = time.monotonic()
    worker = plat.start_worker(f"bench-{name}", sessions, task=name)
    try:
        await asyncio.to_thread(plat.wait_workers, 1, task=name)
        await asyncio.to_thread(
            wait_for, lambda: name in _health(plat)["tasks"], 30, f"the catalog to list {name}"
        )
        counts = [seeds // sessions + (k < seeds % sessions) for k in range(sessions)]

        async def session(k: int, n: int) -> list[EpisodeResult]:
            client = await GatewayClient.open(plat.ws_url, name)
            out = []
            try:
                for i in range(n):
                    expert = task.expert(seed=100 * k + i)
                    r = await client.episode(expert, max_steps=max_steps, timeout=30)
                    out.append(r)
                    finished.append(r)
                    lag = (
                        f"lag p50 {statistics.median(r.lags[1:]):.0f} max {max(r.lags[1:])}"
                        if r.lags[1:]
                        else ""
                    )
                    print(
                        f"  {name:<12} {len(finished):>2}/{seeds} slot {client.slot} "
                        f"{'ok  ' if r.success else 'FAIL'} {r.steps} steps, "
                        f"stage {r.stages[-1] if r.stages else 0}/{run.subgoals}, {lag}, skipped {r.skipped}"
                        + ("" if r.success else f", ended in phase {getattr(expert, 'phase', '?')!r}"),
                        flush=True,
                    )
            finally:
                await client.close()
            return out

        finished: list[EpisodeResult] = []
        for res in await asyncio.gather(*(session(k, n) for k, n in enumerate(counts) if n)):
            run.results.extend(res)
    finally:
        worker.terminate()
        await asyncio.to_thread(worker.wait, 30)
    run.wall_s = time.monotonic() - t0
    return run


def _health(plat: Platform) -> dict:
    with urllib.request.urlopen(f"{plat.http_url}/healthz", timeout=2) as resp:
        return json.loads(resp.read())


def replay(plat: Platform, run: TaskRun, limit: int) -> None:
    """Re-simulate the run's recorded demos (the first `limit`, 0: all); check the recorded stages too.

    Called after every episode is over: replaying in this process while sessions run would hold the
    GIL and make the clients answer late."""
    names = {r.demo for r in run.results if r.demo}
    if limit:
        names = set(sorted(names)[:limit])
    replayer = Replayer(run.name)
    try:
        for path in glob.glob(f"{plat.env['COBALT_DATA_DIR']}/{run.name}-*.hdf5"):
            with h5py.File(path, "r") as f:
                for name in sorted(names & set(f["data"])):
                    demo = f["data"][name]
                    run.replayed += 1
                    run.replay_exact += replayer.divergence(demo["states"][()], demo["actions"][()]) == 0.0
                    stage = demo["obs"]["subgoal_stage"][()]
                    run.recorded_in_order &= bool(stage[0] == 0 and np.all(np.diff(stage) >= 0))
    finally:
        replayer.close()


async def run_all(plat: Platform, names: list[str], args: argparse.Namespace) -> list[TaskRun]:
    gate = asyncio.Semaphore(args.parallel)

    async def one(name: str) -> TaskRun:
        async with gate:
            print(f"{name}: starting ({args.sessions} sessions)", flush=True)
            run = await run_task(plat, name, args.seeds, args.sessions, args.max_steps)
            print(f"{name}: {run.successes}/{args.seeds} in {run.wall_s:.0f} s", flush=True)
            return run

    order = sorted(names, key=lambda n: -LENGTH.get(n, 100))
    runs = await asyncio.gather(*(one(n) for n in order))
    return sorted(runs, key=lambda r: r.name)


def table(runs: list[TaskRun], seeds: int) -> str:
    rows = [
        f"| task | successes/{seeds} | median steps | sub-goals in order | replay exact"
        " | lag ticks p50 / max |",
        "|---|---|---|---|---|---|",
    ]
    for r in runs:
        p50, worst = r.lag()
        rows.append(
            f"| {r.name} | {r.successes}/{len(r.results)}"
            f" | {statistics.median(x.steps for x in r.results):.0f}"
            f" | {'yes' if r.in_order else 'no'} | {'yes' if r.replay_exact == r.replayed > 0 else 'no'}"
            f" ({r.replay_exact}/{r.replayed}) | {p50:.0f} / {worst} |"
        )
    return "\n".join(rows)


def plot(runs: list[TaskRun], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.8))
    names = [r.name for r in runs]
    x = np.arange(len(runs))
    rate = [100.0 * r.successes / max(1, len(r.results)) for r in runs]
    a.bar(x, rate, color=["tab:green" if v >= 90 else "tab:red" for v in rate])
    a.axhline(90, color="k", ls="--", lw=1, label="90 %")
    a.set_xticks(x, names, rotation=30, ha="right")
    a.set_ylim(0, 105)
    a.set_ylabel("expert success through the gateway (%)")
    a.legend(loc="lower left")
    b.boxplot([[e.steps for e in r.results] for r in runs], tick_labels=names)
    b.tick_params(axis="x", rotation=30)
    b.set_ylabel("episode steps (20 Hz ticks)")
    fig.suptitle(f"Scripted experts, {len(runs[0].results) if runs else 0} seeded episodes per task")
    fig.tight_layout()
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20, help="episodes per task")
    ap.add_argument("--sessions", type=int, default=5, help="parallel sessions (worker slots) per task")
    ap.add_argument("--parallel", type=int, default=2, help="tasks at once")
    ap.add_argument("--max-steps", type=int, default=1200)
    ap.add_argument("--replay", type=int, default=5, help="demos per task to re-simulate (0: all)")
    ap.add_argument("--tasks", default="", help="comma-separated names (default: every task with an expert)")
    ap.add_argument("--plot", default="docs/bench/bench_experts.png")
    args = ap.parse_args(argv)
    wanted = [t for t in args.tasks.split(",") if t]
    names = wanted or SUITE
    print(
        f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC; load average "
        f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}; "
        f"python -m benchmarks.bench_experts {' '.join(sys.argv[1:])}",
        flush=True,
    )
    t0 = time.monotonic()
    rs = RedisServer()
    plat = make_platform(rs, COBALT_RESET_SEED="0")
    try:
        plat.start_gateway()
        runs = asyncio.run(run_all(plat, names, args))
        print("replaying the recorded demos", flush=True)
        for run in runs:
            replay(plat, run, args.replay)
    finally:
        plat.stop()
        rs.stop()
        shutil.rmtree(rs.dir, ignore_errors=True)
    print(f"\n{table(runs, args.seeds)}\n\nwall {time.monotonic() - t0:.0f} s")
    if args.plot:
        plot(runs, args.plot)
        print(f"plot: {args.plot}")
    return 0 if all(r.successes >= 0.9 * len(r.results) for r in runs) else 1


if __name__ == "__main__":
    raise SystemExit(main())

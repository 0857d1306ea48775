"""A task's physics timestep: expert success, replay exactness and physics cost at 2, 5 and 10 ms.

For each timestep (substeps adjusted so a tick still spans 50 ms: `worker.tasks.with_timestep`) the
task's scripted expert runs `--seeds` seeded episodes in process (`worker.experts.driver`: the
worker's controller, action encoding and engine, no servers). Per timestep: how many episodes
reached each sub-goal (for Lift: grasped, lifted) and ended in success, the mean episode length,
how many demos replay exactly (re-simulating the recorded actions from the first state through
`worker.replay.Replayer`, the path `cobalt data replay` takes, gives divergence 0), the largest
divergence, and the median `VectorEnv.step` time per slot per tick (8 slots, one thread).

    python -m benchmarks.bench_timestep --task lift --seeds 20
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from worker.engine import VectorEnv
from worker.experts.driver import InProcessDriver
from worker.replay import Replayer
from worker.tasks import get_task, with_timestep

TIMESTEPS = (0.002, 0.005, 0.01)


def step_ms_per_slot(task, slots: int = 8, ticks: int = 30) -> float:
    """Median ms of one engine tick per slot (IK + servos + substeps), slots holding their pose."""
    with VectorEnv(task, slots, threads=1) as env:
        pos, quat = env.ee_poses(list(range(slots)))
        grip, active = np.zeros(slots), np.ones(slots, dtype=bool)
        times = []
        for _ in range(ticks):
            t0 = time.perf_counter()
            env.step(pos, quat, grip, active)
            times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3 / slots


def measure(name: str, timestep: float, seeds: int, max_steps: int) -> dict:
    task = with_timestep(get_task(name), timestep)
    stages = len(task.subgoals)
    reached = [0] * stages
    ok, lengths, exact, worst = 0, [], 0, 0.0
    replayer = Replayer(name, timestep=timestep)
    with InProcessDriver(task) as driver:
        for seed in range(seeds):
            run = driver.run(task.expert(seed=seed), seed=seed, max_steps=max_steps)
            ok += run.success
            lengths.append(run.steps)
            top = max(run.stages, default=0)
            for k in range(min(top, stages)):
                reached[k] += 1
            div = replayer.divergence(np.array(run.states), np.array(run.actions))
            exact += div == 0.0
            worst = max(worst, div)
    replayer.close()
    return {
        "timestep": timestep,
        "substeps": task.substeps,
        "reached": reached,
        "success": ok,
        "steps": statistics.mean(lengths),
        "exact": exact,
        "worst": worst,
        "ms": step_ms_per_slot(task),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="lift")
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--max-steps", type=int, default=1200)
    parser.add_argument("--timesteps", type=float, nargs="*", default=list(TIMESTEPS))
    args = parser.parse_args(argv)
    task = get_task(args.task)
    if task.expert is None:
        raise SystemExit(f"task {args.task} has no scripted expert")
    names = [g.name for g in task.subgoals]
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    print(
        f"task={args.task} seeds={args.seeds} (0..{args.seeds - 1}) max_steps={args.max_steps} "
        f"cpus={os.cpu_count()} load={os.getloadavg()[0]:.2f} {when}"
    )
    head = f"{'dt ms':>6} {'substeps':>8} | " + " ".join(f"{n[:16]:>16}" for n in names)
    head += f" | {'success':>7} {'steps':>6} | {'replay exact':>12} {'max div':>8} | {'ms/slot/tick':>12}"
    print(head)
    print("-" * len(head))
    for timestep in args.timesteps:
        r = measure(args.task, timestep, args.seeds, args.max_steps)
        n = args.seeds
        cells = " ".join(f"{f'{c}/{n}':>16}" for c in r["reached"])
        ok, exact = f"{r['success']}/{n}", f"{r['exact']}/{n}"
        print(
            f"{timestep * 1e3:>6.0f} {r['substeps']:>8} | {cells} | {ok:>7} {r['steps']:>6.0f} | "
            f"{exact:>12} {r['worst']:>8.1e} | {r['ms']:>12.3f}",
            flush=True,
        )
    print("(sub-goal columns: episodes that reached it; replay exact: divergence 0 re-simulating the demo)")


if __name__ == "__main__":
    main()

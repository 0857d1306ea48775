"""Per-tick physics cost of N slots: raw stepping versus the full engine (IK + servos + stepping).

`raw_step_times` is the baseline: N MjData of the task's model stepped `substeps` per tick with the
same thread-pool chunking as `worker.engine.VectorEnv`, but no controller. `engine_step_times`
runs `VectorEnv.step` holding every slot at its home pose. The difference is the controller's
cost. Prints p50/p99 in ms per tick. Run it on an otherwise idle machine:

    python -m benchmarks.bench_physics --ticks 200
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np

from worker.engine import VectorEnv
from worker.tasks import TaskSpec, get_task

SLOT_COUNTS = (1, 8, 16, 32, 64)


def raw_step_times(task: TaskSpec, n: int, ticks: int, threads: int = 2, warmup: int = 5) -> list[float]:
    """Seconds per tick for N slots stepped without any controller (the baseline)."""
    model = task.build_model()
    home = model.key("home").id
    datas = [mujoco.MjData(model) for _ in range(n)]
    for d in datas:
        mujoco.mj_resetDataKeyframe(model, d, home)
        mujoco.mj_forward(model, d)
    chunks = [[datas[i] for i in c] for c in np.array_split(np.arange(n), max(1, threads)) if c.size]

    def run(chunk: list[mujoco.MjData]) -> None:
        for d in chunk:
            mujoco.mj_step(model, d, nstep=task.substeps)

    times: list[float] = []
    with ThreadPoolExecutor(max(1, threads)) as pool:
        for k in range(warmup + ticks):
            t0 = time.perf_counter()
            if threads > 1 and n > 1:
                for f in [pool.submit(run, c) for c in chunks]:
                    f.result()
            else:
                run(datas)
            if k >= warmup:
                times.append(time.perf_counter() - t0)
    return times


def engine_step_times(task: TaskSpec, n: int, ticks: int, threads: int = 2, warmup: int = 5) -> list[float]:
    """Seconds per `VectorEnv.step` for N active slots holding their home TCP pose."""
    with VectorEnv(task, n, threads=threads) as env:
        poses = [env.ee_pose(s) for s in range(n)]
        pos = np.array([p for p, _ in poses])
        quat = np.array([q for _, q in poses])
        grip = np.zeros(n)
        active = np.ones(n, dtype=bool)
        times: list[float] = []
        for k in range(warmup + ticks):
            t0 = time.perf_counter()
            env.step(pos, quat, grip, active)
            if k >= warmup:
                times.append(time.perf_counter() - t0)
        return times


def _ms(times: list[float], q: float) -> float:
    return float(np.percentile(times, q)) * 1e3


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="lift")
    parser.add_argument("--ticks", type=int, default=200)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--slots", type=int, nargs="*", default=list(SLOT_COUNTS))
    args = parser.parse_args(argv)
    task = get_task(args.task)
    print(f"task={task.name} substeps={task.substeps} threads={args.threads} ticks={args.ticks}")
    print(f"{'N':>4} {'raw p50':>9} {'raw p99':>9} {'engine p50':>11} {'engine p99':>11} {'ms/slot':>8}")
    for n in args.slots:
        raw = raw_step_times(task, n, args.ticks, args.threads)
        eng = engine_step_times(task, n, args.ticks, args.threads)
        print(
            f"{n:>4} {_ms(raw, 50):>9.2f} {_ms(raw, 99):>9.2f} {_ms(eng, 50):>11.2f} {_ms(eng, 99):>11.2f}"
            f" {_ms(eng, 50) / n:>8.3f}"
        )


if __name__ == "__main__":
    main()

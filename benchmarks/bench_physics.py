"""Per-tick physics cost of N slots: raw stepping versus the full engine (IK + servos + stepping).

`raw_step_times` is the baseline: N MjData of the task's model stepped `substeps` per tick with the
same thread-pool chunking as `worker.engine.VectorEnv`, but no controller. `engine_step_times`
runs `VectorEnv.step` holding every slot at its home pose, with the batched IK (`engine`) and with
the per-slot reference IK (`per-slot`, `--per-slot`). The difference to raw is the controller's
cost. Prints p50/p99 in ms per tick. Run it on an otherwise idle machine:

    python -m benchmarks.bench_physics --ticks 200
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np

from worker.engine import IkMode, VectorEnv
from worker.tasks import TaskSpec, get_task

SLOT_COUNTS = (1, 8, 16, 32, 64)


class RawStepper:
    """The baseline: N MjData of the task's model stepped `substeps` per tick with the engine's
    thread-pool chunking, and nothing else (no controller, no I/O)."""

    def __init__(self, task: TaskSpec, n: int, threads: int = 2) -> None:
        self.model, self.substeps, self.n = task.build_model(), task.substeps, n
        home = self.model.key("home").id
        self.datas = [mujoco.MjData(self.model) for _ in range(n)]
        for d in self.datas:
            mujoco.mj_resetDataKeyframe(self.model, d, home)
            mujoco.mj_forward(self.model, d)
        self.threads = max(1, threads)
        split = np.array_split(np.arange(n), self.threads)
        self.chunks = [[self.datas[i] for i in c] for c in split if c.size]
        self.pool = ThreadPoolExecutor(self.threads)

    def _run(self, chunk: list[mujoco.MjData]) -> None:
        for d in chunk:
            mujoco.mj_step(self.model, d, nstep=self.substeps)

    def tick(self) -> float:
        """Step every slot once; seconds it took."""
        t0 = time.perf_counter()
        if self.threads > 1 and self.n > 1:
            for f in [self.pool.submit(self._run, c) for c in self.chunks]:
                f.result()
        else:
            self._run(self.datas)
        return time.perf_counter() - t0

    def close(self) -> None:
        self.pool.shutdown()


def raw_step_times(task: TaskSpec, n: int, ticks: int, threads: int = 2, warmup: int = 5) -> list[float]:
    """Seconds per tick for N slots stepped without any controller (the baseline)."""
    raw = RawStepper(task, n, threads)
    times = [raw.tick() for _ in range(warmup + ticks)][warmup:]
    raw.close()
    return times


def engine_step_times(
    task: TaskSpec, n: int, ticks: int, threads: int = 2, warmup: int = 5, ik: IkMode = "batch"
) -> list[float]:
    """Seconds per `VectorEnv.step` for N active slots holding their home TCP pose."""
    with VectorEnv(task, n, threads=threads, ik=ik) as env:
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


def interleaved_times(
    task: TaskSpec, n: int, ticks: int, threads: int = 2, per_slot: bool = False, warmup: int = 5
) -> dict[str, list[float]]:
    """Raw stepping and the engine(s), one tick of each in turn: all see the same machine load."""
    raw = RawStepper(task, n, threads)
    modes: list[IkMode] = ["batch", "per_slot"] if per_slot else ["batch"]
    envs = {mode: VectorEnv(task, n, threads=threads, ik=mode) for mode in modes}
    targets = {mode: env.ee_poses(range(n)) for mode, env in envs.items()}
    grip, active = np.zeros(n), np.ones(n, dtype=bool)
    times: dict[str, list[float]] = {"raw": [], **{mode: [] for mode in modes}}
    for k in range(warmup + ticks):
        raw_s = raw.tick()
        if k >= warmup:
            times["raw"].append(raw_s)
        for mode, env in envs.items():
            t0 = time.perf_counter()
            env.step(*targets[mode], grip, active)
            if k >= warmup:
                times[mode].append(time.perf_counter() - t0)
    raw.close()
    for env in envs.values():
        env.close()
    return times


def _ms(times: list[float], q: float) -> float:
    return float(np.percentile(times, q)) * 1e3


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="lift")
    parser.add_argument("--ticks", type=int, default=200)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--slots", type=int, nargs="*", default=list(SLOT_COUNTS))
    parser.add_argument("--per-slot", action="store_true", help="also time the per-slot reference IK")
    args = parser.parse_args(argv)
    task = get_task(args.task)
    print(f"task={task.name} substeps={task.substeps} threads={args.threads} ticks={args.ticks} "
          f"load={os.getloadavg()[0]:.2f} (raw and engines interleaved tick by tick)")
    head = f"{'N':>4} {'raw p50':>9} {'raw p99':>9} {'engine p50':>11} {'engine p99':>11} {'overhead':>9}"
    print(head + (f" {'per-slot p50':>13} {'per-slot p99':>13} {'overhead':>9}" if args.per_slot else ""))
    for n in args.slots:
        t = interleaved_times(task, n, args.ticks, args.threads, per_slot=args.per_slot)
        raw, eng = t["raw"], t["batch"]
        line = (f"{n:>4} {_ms(raw, 50):>9.2f} {_ms(raw, 99):>9.2f} {_ms(eng, 50):>11.2f}"
                f" {_ms(eng, 99):>11.2f} {_ms(eng, 50) / _ms(raw, 50) - 1:>9.0%}")
        if args.per_slot:
            ref = t["per_slot"]
            line += f" {_ms(ref, 50):>13.2f} {_ms(ref, 99):>13.2f} {_ms(ref, 50) / _ms(raw, 50) - 1:>9.0%}"
        print(line, flush=True)
    print("(ms per tick; overhead = engine p50 / raw p50 - 1)")


if __name__ == "__main__":
    main()

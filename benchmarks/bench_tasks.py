"""Per task: physics cost per slot per tick, render cost per camera, and sessions per worker.

Physics: `VectorEnv.step` of `--slots` slots holding their start pose (IK of every arm + servos + `substeps`
physics steps), one thread, median ms per slot per tick. Render: one 128x128 frame of each camera
(`worker.render.SlotRenderer`, the worker's renderer: EGL, Mesa llvmpipe on a CPU node), median ms.
Sessions per worker: how many slots fit one core's 50 ms tick at 80 % load, without video
(physics only) and with the front camera rendered every tick (encoding not included: see
bench_video for H.264). Also the in-process expert: success over `--seeds` seeded resets and the
mean episode length. Writes a PNG next to the table (`--plot`).

    python -m benchmarks.bench_tasks --ticks 20 --seeds 5
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from worker.engine import VectorEnv
from worker.experts.driver import InProcessDriver
from worker.render import SlotRenderer
from worker.tasks import RenderSpec, all_tasks, timestep_of

BUDGET_MS = 0.8 * 50.0  # one core, 80 % of a 20 Hz tick


def physics_ms(task, slots: int, ticks: int) -> float:
    with VectorEnv(task, slots, threads=1) as env:
        pos, quat = env.ee_poses_rows(list(range(slots)))  # one row per arm (multi-arm tasks)
        grip, active = np.zeros(len(pos)), np.ones(slots, dtype=bool)
        env.step(pos, quat, grip, active)
        times = []
        for _ in range(ticks):
            t0 = time.perf_counter()
            env.step(pos, quat, grip, active)
            times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1000.0 / slots


def render_ms(task, camera: str, frames: int) -> float:
    with VectorEnv(task, 1, threads=1) as env:
        r = SlotRenderer(env.model, RenderSpec(camera=camera))
        try:
            r.render(env.data[0])
            times = []
            for _ in range(frames):
                t0 = time.perf_counter()
                r.render(env.data[0])
                times.append(time.perf_counter() - t0)
        finally:
            r.close()
    return statistics.median(times) * 1000.0


def expert_stats(task, seeds: int) -> tuple[int, float]:
    if task.expert is None or seeds <= 0:
        return 0, float("nan")
    with InProcessDriver(task) as d:
        runs = [d.run(task.expert(seed=s), seed=s, max_steps=1200) for s in range(seeds)]
    return sum(r.success for r in runs), statistics.mean(r.steps for r in runs)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--slots", type=int, default=4)
    ap.add_argument("--ticks", type=int, default=20)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--seeds", type=int, default=5, help="expert episodes per task (0: skip)")
    ap.add_argument("--tasks", default="", help="comma-separated names (default: every installed task)")
    ap.add_argument("--plot", default="docs/bench/bench_tasks.png")
    args = ap.parse_args(argv)
    wanted = {t for t in args.tasks.split(",") if t}
    tasks = [t for t in all_tasks() if not wanted or t.name in wanted]
    print(
        f"# bench_tasks: {args.slots} slots x {args.ticks} ticks, {args.frames} frames/camera, "
        f"{args.seeds} expert seeds; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
    )
    head = (
        "task",
        "arms",
        "dt ms",
        "physics ms/slot",
        "front ms",
        "wrist ms",
        "sessions",
        "w/ video",
        "expert",
        "steps",
    )
    print("| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    rows = []
    for task in tasks:
        phys = physics_ms(task, args.slots, args.ticks)
        cams = {c: render_ms(task, c, args.frames) for c in task.cameras[:2]}
        ok, steps = expert_stats(task, args.seeds)
        front = cams.get("front", float("nan"))
        row = (
            task.name,
            phys,
            cams.get("front", float("nan")),
            cams.get("wrist", float("nan")),
            int(BUDGET_MS // phys),
            int(BUDGET_MS // (phys + front)),
            ok,
            steps,
        )
        rows.append(row)
        print(
            f"| {task.name} | {len(task.arms)} | {timestep_of(task) * 1000:g} | {phys:.2f} | {row[2]:.1f} | "
            f"{row[3]:.1f} | {row[4]} | {row[5]} | {ok}/{args.seeds} | {steps:.0f} |",
            flush=True,
        )
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        names = [r[0] for r in rows]
        x = np.arange(len(rows))
        fig, ax = plt.subplots(figsize=(8, 3.5))
        ax.bar(x - 0.25, [r[1] for r in rows], 0.25, label="physics + IK per slot per tick")
        ax.bar(x, [r[2] for r in rows], 0.25, label="render front 128²")
        ax.bar(x + 0.25, [r[3] for r in rows], 0.25, label="render wrist 128²")
        ax.set_xticks(x, names, rotation=20)
        ax.set_ylabel("ms (median, shared 2-core machine)")
        ax.set_title("bench_tasks: cost per task")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=110)
        print(f"\nplot: {args.plot}")


if __name__ == "__main__":
    main()

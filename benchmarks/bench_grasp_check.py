"""What `grasped` (the kinematic hold check behind every "... grasped" sub-goal) costs per slot per tick.

Replays the scripted expert's episodes of the tasks whose sub-goals use it (approach, grasp, carry,
release: the states an operator's slot goes through), and times the check on every state (median of
`--repeats` calls), grouped by where the fingers are: "far" (every finger geom more than 3 cm from
the object), "near" (one within 3 cm, not held) and "held". Beside it, in the same
run on the same states, the definition it must agree with: every finger pair's exact distance
(`mj_geomDistance` on all pairs), and the two answers are compared on every state. It runs in the
stepping threads but holds the GIL, so it adds to the serial part of a tick.

    python -m benchmarks.bench_grasp_check --seeds 2 --plot docs/bench_grasp_check.png
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco

from worker import scene
from worker.experts.driver import InProcessDriver
from worker.tasks import get_task
from worker.tasks.common import finger_geoms, geom_gap, grasped, grasped_all_pairs
from worker.tasks.pour import MUG_GEOMS
from worker.tasks.two_arm_lift import HANDLES

CHECKS = {  # task -> (arm name prefix, the geoms its sub-goals pass to grasped)
    "lift": [("", "cube_geom")],
    "cleanup": [("", "banana_geom")],
    "pour": [("", MUG_GEOMS)],
    "two_arm_lift": [(scene.arm_prefix(arm), HANDLES[arm]) for arm in (0, 1)],
}


def per_call_us(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e6


def where(model: mujoco.MjModel, data: mujoco.MjData, names: tuple[str, ...] | str, prefix: str) -> str:
    if grasped(model, data, names, prefix=prefix):
        return "held"
    gids = [model.geom(g).id for g in ((names,) if isinstance(names, str) else names)]
    fingers = finger_geoms(model, prefix)
    reach = min(geom_gap(model, data, f, g, cap=1.0) for finger in fingers for f in finger for g in gids)
    return "near" if reach < 0.03 else "far"


def measurer(env, checks: list, rows: dict[str, list[tuple[float, float, bool]]], repeats: int):
    """The driver's per-step hook: time both checks on slot 0's state and note whether they agree."""

    def measure(_tick: int, _obs: object) -> None:
        m, d = env.model, env.data[0]
        for prefix, names in checks:
            fast = per_call_us(lambda: grasped(m, d, names, prefix=prefix), repeats)  # noqa: B023
            full = per_call_us(lambda: grasped_all_pairs(m, d, names, prefix=prefix), repeats)  # noqa: B023
            same = grasped(m, d, names, prefix=prefix) == grasped_all_pairs(m, d, names, prefix=prefix)
            rows[where(m, d, names, prefix)].append((fast, full, same))

    return measure


def plot(table: list[tuple[str, str, float, float]], path: str) -> None:
    """Bars per task and finger position: `grasped` beside the all-pairs check, µs per call."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.5))
    x = range(len(table))
    ax.bar([i - 0.2 for i in x], [r[2] for r in table], 0.4, label="grasped (the tick's check)")
    ax.bar([i + 0.2 for i in x], [r[3] for r in table], 0.4, label="every pair's exact distance")
    ax.set_xticks(list(x), [f"{r[0]}\n{r[1]}" for r in table], fontsize=7)
    ax.set_ylabel("µs per call (median over states)")
    ax.legend(fontsize=8)
    ax.set_title("Grasp check along scripted-expert episodes", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--plot", help="write a PNG of the table here")
    args = ap.parse_args(argv)
    table: list[tuple[str, str, float, float]] = []
    print(f"{'task':>13} | {'where':>5} {'states':>6} | {'grasped us':>10} | {'all pairs us':>12} | same")
    for name, checks in CHECKS.items():
        task = get_task(name)
        rows: dict[str, list[tuple[float, float, bool]]] = {"far": [], "near": [], "held": []}
        with InProcessDriver(task) as driver:
            env = driver.env

            for seed in range(args.seeds):
                driver.run(
                    task.expert(seed=seed),
                    seed=seed,
                    max_steps=400,
                    on_step=measurer(env, checks, rows, args.repeats),
                )
        for kind, got in rows.items():
            if got:
                fast = statistics.median(r[0] for r in got)
                full = statistics.median(r[1] for r in got)
                same = "yes" if all(r[2] for r in got) else "NO"
                table.append((name, kind, fast, full))
                print(f"{name:>13} | {kind:>5} {len(got):>6} | {fast:>10.1f} | {full:>12.1f} | {same}")
    print("(median per call over the states; 'near': a finger geom within 3 cm of the object, not held)")
    if args.plot:
        plot(table, args.plot)
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()

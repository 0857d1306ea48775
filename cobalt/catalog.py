"""`cobalt tasks`: the installed tasks (built-in and `cobalt.tasks` entry points) with their cost.

The cost per slot is measured here and now: a few ticks of a small vectorized engine holding the
robot still (physics and IK, no rendering), in milliseconds of this machine's CPU per slot per tick.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "tasks", help="list the installed tasks: description, cameras, timestep, cost per slot"
    )
    p.add_argument("--json", action="store_true", help="one JSON object per task")
    p.add_argument("--ticks", type=int, default=20, help="ticks measured per task (0: do not measure)")
    p.add_argument("--slots", type=int, default=4, help="slots of the measured engine")


def measure_ms_per_slot(task: Any, slots: int = 4, ticks: int = 20) -> float:
    """Median physics + IK milliseconds per slot per tick, holding every slot at its start pose."""
    import numpy as np

    from worker.engine import VectorEnv

    with VectorEnv(task, slots, threads=1) as env:
        pos, quat = env.ee_poses_rows(list(range(slots)))  # one row per arm (multi-arm tasks)
        grip, active = np.zeros(len(pos)), np.ones(slots, dtype=bool)
        env.step(pos, quat, grip, active)  # warm up
        times = []
        for _ in range(ticks):
            t0 = time.perf_counter()
            env.step(pos, quat, grip, active)
            times.append(time.perf_counter() - t0)
    return float(np.median(times)) * 1000.0 / slots


def rows(ticks: int = 20, slots: int = 4) -> list[dict[str, Any]]:
    from worker.tasks import all_tasks, broken

    out = []
    for task in all_tasks():
        row = task.info()
        row["source"] = task.source
        row["expert"] = task.expert is not None
        row["ms_per_slot_tick"] = round(measure_ms_per_slot(task, slots, ticks), 3) if ticks > 0 else None
        out.append(row)
    for name, why in broken().items():
        out.append({"name": name, "error": why})
    return out


def run(args: argparse.Namespace) -> int:
    table = rows(args.ticks, args.slots)
    if args.json:
        for row in table:
            print(json.dumps(row))
        return 0
    for row in table:
        if "error" in row:
            print(f"{row['name']}: failed to load: {row['error']}\n")
            continue
        cost = (
            "not measured"
            if row["ms_per_slot_tick"] is None
            else f"{row['ms_per_slot_tick']:.2f} ms/slot/tick"
        )
        print(f"{row['name']}  ({row['source']})")
        print(f"  {row['description']}")
        print(
            f"  cameras: {', '.join(row['cameras'])} · physics timestep {row['physics_timestep'] * 1000:g} ms"
            f" · {row['rate_hz']:g} Hz · {cost}"
        )
        print(f"  why this timestep: {row['physics_timestep_reason']}")
        if row["subgoals"]:
            print(f"  sub-goals: {' → '.join(row['subgoals'])}")
        print(f"  scripted expert: {'yes' if row['expert'] else 'no'}\n")
    return 0

"""What appending one demo to a local robomimic file costs as the file grows: the kept `next_demo`
attribute (one name lookup) against finding the next name by listing every demo (what
`DemoFileWriter` did before, and still does for a file without the attribute); and what a sweep of
leftover journals (a worker killed mid-episode) costs in the full file: the episode ids read once
for the sweep against once per journal (what the sweep did before).

One file grows to `--sizes`' largest with Lift-sized demos (100 steps at 20 Hz: actions, states,
five observation keys and their next_obs, targets, raw commands, timestamps, twelve metrics). At each
size, `--reps` appends of each variant alternate on the same file; the "listing" variant has the
attribute removed just before its append (outside the timing), so it takes the fallback path: the
same HDF5 writes, plus the listing. Then `--journals` leftover journals (100 steps each, the end
frame missing) are swept into the full file twice, this tree's `finalize_journals` and the same
sweep with the ids read per journal (the writer's `episode_names` returning None, so each commit
reads every demo's id, as each did before). The figures are the process's CPU time
(time.process_time), per demo as a median and per sweep; a campaign's file (the reference collected
7,500 demos over six tasks) is what the largest sizes stand for.

    python -m benchmarks.bench_demo_file --sizes 100,1000,2000,4000,8000 --reps 15 --journals 16 \
        --plot docs/bench_demo_file.png
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from dataset.episode import Episode
from dataset.journal import Journal, finalize_journals
from dataset.robomimic import DemoFileWriter, make_env_args

STEPS = 100
OBS_DIMS = {"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2, "robot0_joint_pos": 7,
            "object": 7}  # fmt: skip


def lift_sized_episode(i: int, rng: np.random.Generator) -> Episode:
    t = np.arange(STEPS) * 0.05
    return Episode(
        actions=rng.uniform(-1, 1, (STEPS, 7)), states=rng.normal(size=(STEPS, 40)),
        obs={k: rng.normal(size=(STEPS, n)) for k, n in OBS_DIMS.items()},
        rewards=np.zeros(STEPS), successes=np.zeros(STEPS, dtype=bool),
        raw_actions=rng.normal(size=(STEPS, 16)),
        targets={"pos": np.zeros((STEPS, 3)), "quat": np.zeros((STEPS, 4)), "gripper": np.zeros((STEPS, 1))},
        client_sent=t, gateway_received=t, worker_applied=t, operator="op", device="keyboard", task="lift",
        region="local", session=f"s{i % 64}", episode_id=f"e{i}", end_reason="success", start_time=0.0,
        end_time=5.0, success=True, metrics={f"metric{j}": 1.0 for j in range(12)},
    )  # fmt: skip


def leftover_journals(directory: Path, count: int, rng: np.random.Generator) -> None:
    """`count` journals of 100 Lift-sized steps whose writer died before their end frame."""
    for i in range(count):
        ep = lift_sized_episode(i, rng)
        journal = Journal(directory, session=f"s{i}", episode_id=f"left-{rng.integers(1 << 60)}", task="lift")
        for t in range(STEPS):
            journal.append_step(
                action=ep.actions[t], state=ep.states[t], obs={k: v[t] for k, v in ep.obs.items()},
                raw_action=ep.raw_actions[t], worker_applied=t * 0.05,
                target={k: v[t] for k, v in ep.targets.items()},
            )  # fmt: skip
        journal.close()


def sweep(writer: DemoFileWriter, journals: int, where: str, rng: np.random.Generator) -> dict[str, float]:
    """CPU seconds of sweeping `journals` leftover journals: ids read once, then read per journal."""
    out = {}
    for variant in ("once", "per journal"):
        with tempfile.TemporaryDirectory(dir=where) as d:
            leftover_journals(Path(d), journals, rng)
            if variant == "per journal":
                writer.episode_names = lambda: None  # type: ignore[method-assign,assignment,return-value]
            t0 = time.process_time()
            assert len(finalize_journals(d, writer, metrics_fn=None)) == journals
            out[variant] = time.process_time() - t0
    return out


def measure(sizes: list[int], reps: int, path: Path) -> tuple[DemoFileWriter, list[dict[str, float]]]:
    """Grow the file at `path` through `sizes`, timing `reps` appends of each variant at each."""
    rng = np.random.default_rng(0)
    writer = DemoFileWriter(path, make_env_args("lift"))
    rows, count = [], 0
    for size in sizes:
        while count < size:
            writer.append_demo(lift_sized_episode(count, rng))
            count += 1
        times: dict[str, list[float]] = {"kept": [], "listing": []}
        for _ in range(reps):
            for variant in ("kept", "listing"):
                episode = lift_sized_episode(count, rng)
                if variant == "listing":
                    with h5py.File(path, "a") as f:
                        del f["data"].attrs["next_demo"]
                t0 = time.process_time()
                writer.append_demo(episode)
                times[variant].append(time.process_time() - t0)
                count += 1
        row = {"size": float(size), **{k: statistics.median(v) * 1e3 for k, v in times.items()}}
        rows.append(row)
        print(f"{size:>6} | {row['kept']:>8.2f} {row['listing']:>9.2f}", flush=True)
    return writer, rows


def plot(rows: list[dict[str, float]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    sizes = [r["size"] for r in rows]
    ax.plot(sizes, [r["listing"] for r in rows], "o-", label="next name by listing every demo (before)")
    ax.plot(sizes, [r["kept"] for r in rows], "o-", label="kept next_demo attribute")
    ax.set_xlabel("demos already in the file")
    ax.set_ylabel("CPU ms per appended demo (median)")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8)
    ax.set_title("Appending a Lift-sized demo to a local robomimic file", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="100,1000,2000,4000,8000", help="demos in the file, ascending")
    parser.add_argument("--reps", type=int, default=15, help="appends of each variant at each size")
    parser.add_argument("--dir", default=tempfile.gettempdir(), help="a directory on the disk to write to")
    parser.add_argument("--journals", type=int, default=16, help="leftover journals to sweep (0: none)")
    parser.add_argument("--plot", help="PNG of ms per demo against the file's size")
    args = parser.parse_args(argv)
    sizes = sorted(int(s) for s in args.sizes.split(","))
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    print(f"bench_demo_file: {stamp}, {args.reps} appends each, load={os.getloadavg()[0]:.2f}")
    print(f"{'demos':>6} | {'kept ms':>8} {'listing ms':>9}  (CPU per appended demo, median)")
    with tempfile.TemporaryDirectory(dir=args.dir) as d:
        writer, rows = measure(sizes, args.reps, Path(d) / "demos.hdf5")
        if args.journals:
            cpu = sweep(writer, args.journals, d, np.random.default_rng(1))
            print(f"sweep of {args.journals} leftover journals into the file: ids read once "
                  f"{cpu['once']:.2f} s CPU, per journal {cpu['per journal']:.2f} s")  # fmt: skip
    if args.plot:
        plot(rows, Path(args.plot))


if __name__ == "__main__":
    main()

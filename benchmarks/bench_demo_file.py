"""What appending one demo to a local robomimic file costs as the file grows: the kept `next_demo`
attribute (one name lookup) against finding the next name by listing every demo (what
`DemoFileWriter` did before, and still does for a file without the attribute).

One file grows to `--sizes`' largest with Lift-sized demos (100 steps at 20 Hz: actions, states,
five observation keys and their next_obs, targets, raw commands, timestamps, twelve metrics). At each
size, `--reps` appends of each variant alternate on the same file; the "listing" variant has the
attribute removed just before its append (outside the timing), so it takes the fallback path: the
same HDF5 writes, plus the listing. The figure is the appending process's CPU time
(time.process_time) per demo, median; a campaign's file (the reference collected 7,500 demos over
six tasks) is what the largest sizes stand for.

    python -m benchmarks.bench_demo_file --sizes 100,1000,2000,4000,8000 --reps 15 \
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


def measure(sizes: list[int], reps: int, where: str) -> list[dict[str, float]]:
    rng = np.random.default_rng(0)
    rows = []
    with tempfile.TemporaryDirectory(dir=where) as d:
        path = Path(d) / "demos.hdf5"
        writer = DemoFileWriter(path, make_env_args("lift"))
        count = 0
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
    return rows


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
    parser.add_argument("--plot", help="PNG of ms per demo against the file's size")
    args = parser.parse_args(argv)
    sizes = sorted(int(s) for s in args.sizes.split(","))
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    print(f"bench_demo_file: {stamp}, {args.reps} appends each, load={os.getloadavg()[0]:.2f}")
    print(f"{'demos':>6} | {'kept ms':>8} {'listing ms':>9}  (CPU per appended demo, median)")
    rows = measure(sizes, args.reps, args.dir)
    if args.plot:
        plot(rows, Path(args.plot))


if __name__ == "__main__":
    main()

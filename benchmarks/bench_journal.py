"""Journal time per tick for N recording slots: fsync inside the write (inline) vs on a `Syncer` thread.

Each tick appends one step (a Lift-sized row: action, raw command, state, observations, target) to
each of N journals, as the worker's recorder does, then sleeps to the next 50 ms; both variants
fsync each journal once a second. Printed: the per-tick time of the N appends (what the tick thread
waits for), p50 / p90 / max. The variants alternate (inline, syncer, inline, syncer) on the same disk.

    python -m benchmarks.bench_journal --slots 64 --ticks 60
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

from dataset.journal import Journal, Syncer

OBS = {
    "robot0_eef_pos": np.zeros(3),
    "robot0_eef_quat": np.zeros(4),
    "robot0_gripper_qpos": np.zeros(2),
    "robot0_joint_pos": np.zeros(7),
    "object": np.zeros(7),
}
TARGET = {"pos": np.zeros(3), "quat": np.zeros(4), "gripper": np.zeros(1)}


def run(slots: int, ticks: int, use_syncer: bool, where: str) -> np.ndarray:
    with tempfile.TemporaryDirectory(dir=where) as d:
        syncer = Syncer() if use_syncer else None
        journals = [Journal(d, session=f"s{i}", fsync_interval_s=1.0, syncer=syncer) for i in range(slots)]
        times = []
        for k in range(ticks):
            t0 = time.perf_counter()
            for j in journals:
                j.append_step(
                    action=np.zeros(7), raw_action=np.zeros(10), state=np.zeros(40), obs=OBS,
                    worker_applied=k * 0.05, target=TARGET,
                )  # fmt: skip
            times.append(time.perf_counter() - t0)
            time.sleep(0.05)
        for j in journals:
            j.close()
        if syncer is not None:
            syncer.stop()
    return np.array(times) * 1e3


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--slots", type=int, default=64)
    parser.add_argument("--ticks", type=int, default=60)
    parser.add_argument("--dir", default=".", help="a directory on the disk the journals go to")
    args = parser.parse_args(argv)
    print(f"bench_journal: {args.slots} journals, {args.ticks} ticks each run, load={os.getloadavg()[0]:.2f}")
    print(f"{'fsync':>7} | {'p50 ms':>7} {'p90 ms':>7} {'max ms':>7}  (journal appends of one tick)")
    for use_syncer in (False, True, False, True):
        t = run(args.slots, args.ticks, use_syncer, args.dir)
        name = "syncer" if use_syncer else "inline"
        print(
            f"{name:>7} | {np.percentile(t, 50):>7.2f} {np.percentile(t, 90):>7.2f} {t.max():>7.2f}",
            flush=True,
        )


if __name__ == "__main__":
    main()

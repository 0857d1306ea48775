"""One worker process with all of a node's slots vs several smaller ones: slot-ticks per second.

The serial Python part of a tick (reading Redis, the controller, the state messages, the journal)
holds the GIL, so one process's stepping threads may not fill the cores. Each configuration runs
`procs` worker processes at once (each a real `WorkerService` with recording on, `slots / procs`
sessions, `threads` stepping threads, engaged pose commands, as `bench_worker_tick` drives them)
for `--seconds`, ticking back to back (no 20 Hz pacing: the figure is capacity), against one shared
Redis. Printed per configuration: slot-ticks per second over all processes (÷ 20 = sessions the
node could serve at 20 Hz if ticks were spread evenly), the median tick, the CPU the workers
used (cores) and slot-ticks per CPU-second (the efficiency, which a busy machine's share of CPU does
not change). The configurations run back to back, twice, in alternating order (ABAB), so a change
in the shared machine's load shows as a difference between the two runs of one configuration.

    python -m benchmarks.bench_processes --slots 64 --seconds 20
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
import tempfile
import time

from cobalt.up import Platform, start_redis


def _worker(url: str, slots: int, threads: int, name: str, seconds: float, out: mp.Queue) -> None:
    from benchmarks.bench_worker_tick import BenchWorker

    with tempfile.TemporaryDirectory() as data_dir:
        w = BenchWorker(url, slots, threads, True, data_dir, name)
        for k in range(5):  # attach every slot first
            w.tick(k)
        times, k = [], 5
        c0, t0 = os.times(), time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            times.append(w.tick(k))
            k += 1
        wall, c1 = time.perf_counter() - t0, os.times()
        out.put(
            (slots * len(times), wall, c1.user + c1.system - c0.user - c0.system, statistics.median(times))
        )
        w.close()


def run(url: str, procs: int, slots: int, threads: int, seconds: float, tag: str) -> dict[str, float]:
    ctx = mp.get_context("spawn")
    out: mp.Queue = ctx.Queue()
    per = slots // procs
    ps = [
        ctx.Process(target=_worker, args=(url, per, threads, f"{tag}p{i}x", seconds, out))
        for i in range(procs)
    ]
    for p in ps:
        p.start()
    results = [out.get(timeout=seconds + 300) for _ in ps]
    for p in ps:
        p.join()
    wall = max(r[1] for r in results)
    return {
        "slot_ticks_s": sum(r[0] for r in results) / wall,
        "cores": sum(r[2] for r in results) / wall,
        "tick_ms": statistics.median(r[3] for r in results) * 1e3,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--slots", type=int, default=64)
    parser.add_argument("--seconds", type=float, default=20.0)
    args = parser.parse_args(argv)
    cpus = os.cpu_count() or 1
    configs = [(1, cpus), (cpus, 1)]  # one process with a thread per core; a process per core
    print(
        f"bench_processes: lift, {args.slots} recording sessions per node, {args.seconds:.0f} s per run, "
        f"cpus={cpus} load={os.getloadavg()[0]:.2f}"
    )
    head = f"{'run':>3} {'procs x slots':>13} {'threads':>7} | {'slot-ticks/s':>12} {'= sessions@20Hz':>15} "
    head += f"{'tick p50 ms':>11} {'cores':>6} {'per core-s':>10}"
    print(head)
    print("-" * len(head))
    platform = Platform()
    url = start_redis(platform)
    try:
        for rnd in range(2):
            order = configs if rnd == 0 else configs[::-1]
            for procs, threads in order:
                r = run(url, procs, args.slots, threads, args.seconds, f"r{rnd}{procs}")
                print(
                    f"{rnd + 1:>3} {f'{procs} x {args.slots // procs}':>13} {threads:>7} | "
                    f"{r['slot_ticks_s']:>12.0f} {r['slot_ticks_s'] / 20:>15.1f} {r['tick_ms']:>11.1f} "
                    f"{r['cores']:>6.2f} {r['slot_ticks_s'] / max(r['cores'], 1e-9):>10.0f}",
                    flush=True,
                )
    finally:
        platform.stop()


if __name__ == "__main__":
    main()

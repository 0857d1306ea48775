"""Where a loaded worker's tick spends its time: py-spy over N recording sessions, top frames printed.

Runs one `WorkerService` (recording on, N sessions claimed through a real Redis, engaged pose
commands moving every slot, as `bench_worker_tick` drives it) tick after tick without sleeping, twice
under py-spy: once sampling every busy thread (the tick thread and the engine's stepping threads:
where the CPU goes) and once with `--gil`, sampling only the thread that holds the GIL (the serial
Python part: what caps one process near one core). Prints, per run, the share of samples each
function is on the stack (inclusive) and at the top of it (self, i.e. its own Python or the C call it
makes, such as `mj_step` inside the engine's `run`), restricted to the tick (the untimed command
writing, the gateway's job, is left out). `held` = GIL tick samples / (rate x the tick loop's wall
time): the fraction of the run in which a thread held the GIL for the tick (1.0 = the serial part
fills one core; py-spy may fall behind its rate on a loaded machine, so it is a lower bound).

    pip install -e '.[bench]'   # py-spy
    python -m benchmarks.profile_worker --slots 64 --ticks 300
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

TICK_MARKERS = ("step_once", "engine.py", "recorder.py", "journal.py", "Syncer")  # frames of the tick's work
UNTIMED = "write_commands"
_FRAME = re.compile(r"^(?P<func>.*?) \((?P<file>[^()]*)\)$")


def _short(frame: str) -> str:
    m = _FRAME.match(frame)
    if not m:
        return frame
    path = m["file"]
    for root in ("site-packages/", "python3.11/"):
        if root in path:
            path = path.split(root, 1)[1]
    return f"{m['func']} ({path})"


def thread_of(stack: str) -> str:
    """Which of the worker's threads a sampled stack belongs to."""
    if "step_once" in stack:
        return "tick thread"
    if "Recorder." in stack or "recorder.py" in stack:
        return "recorder thread (demo writing, metrics)"
    if "Syncer" in stack:
        return "journal fsync thread"
    return "stepping threads (mj_step)"


def threads(raw: str) -> collections.Counter[str]:
    """Tick samples per thread kind."""
    out: collections.Counter[str] = collections.Counter()
    for line in raw.splitlines():
        stack, _, count = line.rpartition(" ")
        if stack and UNTIMED not in stack and any(m in stack for m in TICK_MARKERS):
            out[thread_of(stack)] += int(count)
    return out


def summarize(raw: str, top: int) -> tuple[int, list[tuple[str, float, float]]]:
    """(tick samples, [(frame, inclusive share, self share)]) from py-spy's raw (collapsed) output."""
    incl: collections.Counter[str] = collections.Counter()
    own: collections.Counter[str] = collections.Counter()
    total = 0
    for line in raw.splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack or UNTIMED in stack or not any(m in stack for m in TICK_MARKERS):
            continue
        n = int(count)
        frames = [_short(f) for f in stack.split(";")]
        total += n
        for frame in set(frames):
            incl[frame] += n
        own[frames[-1]] += n
    rows = [(f, incl[f] / total, own[f] / total) for f, _ in own.most_common(top)] if total else []
    return total, rows


def run_inner(slots: int, ticks: int, threads: int, episode_ticks: int) -> None:
    """The profiled process: one recording worker, `ticks` ticks back to back; each session ends its
    episode every `episode_ticks` (staggered), so demos are written while the ticks run."""
    from benchmarks.bench_worker_tick import BenchWorker
    from cobalt.up import Platform, start_redis

    platform = Platform()
    url = start_redis(platform)
    try:
        data_dir = tempfile.mkdtemp(prefix="cobalt-profile-")
        worker = BenchWorker(url, slots, threads, True, data_dir, "prof")
        for k in range(5):  # attach and reset every slot before the profiled part
            worker.tick(k)
        c0, t0 = os.times(), time.perf_counter()
        for k in range(ticks):
            worker.end_episodes(k, episode_ticks)
            worker.tick(k)
        wall, c1 = time.perf_counter() - t0, os.times()
        cpu = c1.user + c1.system - c0.user - c0.system
        print(f"inner: {ticks} ticks in {wall:.1f} s, {wall / ticks * 1e3:.1f} ms/tick", flush=True)
        print(f"inner: process cpu {cpu:.1f} s = {cpu / wall:.2f} cores", flush=True)
    finally:
        platform.stop()
    # Not `worker.close()`: committing the open episodes is shutdown, not the tick the profile is of.
    shutil.rmtree(data_dir, ignore_errors=True)
    os._exit(0)


def profile(args: argparse.Namespace, gil: bool) -> tuple[str, float]:
    """One py-spy run over a fresh inner process: its raw collapsed stacks, the tick loop's seconds."""
    with tempfile.NamedTemporaryFile(suffix=".txt", delete=False) as out:
        path = out.name
    cmd = ["py-spy", "record", "--rate", str(args.rate), "--format", "raw", "--nolineno", "-o", path]
    if gil:
        cmd.append("--gil")
    cmd += ["--", sys.executable, "-m", "benchmarks.profile_worker", "--inner"]
    cmd += ["--slots", str(args.slots), "--ticks", str(args.ticks), "--threads", str(args.threads)]
    cmd += ["--episode-ticks", str(args.episode_ticks)]
    bindir = os.path.dirname(sys.executable)  # py-spy is installed beside this interpreter
    env = {**os.environ, "PATH": bindir + os.pathsep + os.environ.get("PATH", "")}
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    wall = 0.0
    for line in proc.stdout.splitlines():
        if line.startswith("inner:"):
            print(f"  {line}")
            if " ticks in " in line:
                wall = float(line.split(" ticks in ")[1].split(" s")[0])
    with open(path) as fh:
        raw = fh.read()
    os.unlink(path)
    return raw, wall


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--slots", type=int, default=64)
    parser.add_argument("--ticks", type=int, default=300)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--episode-ticks", type=int, default=200, help="each session ends its episode every this many ticks"
    )
    parser.add_argument("--rate", type=int, default=200, help="py-spy samples per second")
    parser.add_argument("--top", type=int, default=15)
    parser.add_argument("--inner", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.inner:
        run_inner(args.slots, args.ticks, args.threads, args.episode_ticks)
        return
    print(
        f"profile_worker: lift, {args.slots} recording sessions, {args.ticks} ticks back to back, "
        f"an episode ends every {args.episode_ticks} ticks per session, "
        f"threads={args.threads}, py-spy {args.rate} Hz, cpus={os.cpu_count()} load={os.getloadavg()[0]:.2f}"
    )
    for gil in (False, True):
        raw, wall = profile(args, gil)
        total, rows = summarize(raw, args.top)
        title = "GIL holder only (--gil): the serial part" if gil else "all busy threads: where the CPU goes"
        print(f"\n[{title}] {total} tick samples")
        if gil and wall:
            print(
                f"  held = {total / (args.rate * wall):.2f} (GIL samples / ({args.rate} Hz x {wall:.1f} s))"
            )
        for kind, n in sorted(threads(raw).items(), key=lambda kv: -kv[1]):
            share = f"{n / total:.0%} of samples"
            if gil and wall:
                share += f", GIL held {n / (args.rate * wall):.0%} of the run"
            print(f"  {kind}: {share}")
        print(f"  {'incl':>6} {'self':>6}  frame")
        for frame, inc, slf in rows:
            print(f"  {inc:>6.1%} {slf:>6.1%}  {frame}")


if __name__ == "__main__":
    main()

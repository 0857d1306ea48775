"""Video cost per session and how many sessions one worker sustains at 20 Hz with video on.

Part 1 (cost split) runs the worker's stages by hand for K moving slots and charges the process CPU
of each stage to it: physics (`VectorEnv.step`, IK included), render (`SlotRenderer`), encode
(RGB->YUV + x264, `SessionEncoder`) and publish (one pipelined XADD per frame to a real Redis).
Part 2 (capacity) runs the real `WorkerService.step_once` on the deadline schedule of `run()`, with
N attached sessions whose commands sway the arm, and raises N until the p50 tick exceeds the period
or more than 5% of ticks overrun. Rendering is >85% of the cost on a CPU (Mesa llvmpipe), so the
answer depends on the machine's other load: the load average is printed before and after.

    python -m benchmarks.bench_video                 # ~40 s on 2 cores
    python -m benchmarks.bench_video --sizes 128 --plot /tmp/video.png
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager

import msgspec
import numpy as np
import redis

from protocol.keys import FRAMES_MAXLEN, PoolKeys
from protocol.local import free_port, redis_server_argv
from protocol.registry import Registry
from protocol.settings import Settings
from worker.encode import SessionEncoder
from worker.engine import VectorEnv
from worker.render import SlotRenderer
from worker.service import WorkerService
from worker.tasks import get_task
from worker.video import parse_video

TASK = get_task("lift")
PERIOD_S = TASK.dt


def load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} CPUs"


@contextmanager
def redis_server() -> Iterator[str]:
    """A private redis-server on a free loopback port (no persistence)."""
    port = free_port()
    workdir = tempfile.mkdtemp(prefix="bench-redis-")
    proc = subprocess.Popen(redis_server_argv(port, workdir), stdout=subprocess.DEVNULL)
    try:
        client = redis.Redis(port=port)
        for _ in range(200):
            try:
                client.ping()
                break
            except redis.ConnectionError:
                time.sleep(0.02)
        yield f"redis://127.0.0.1:{port}/0"
    finally:
        proc.terminate()
        proc.wait(10)
        shutil.rmtree(workdir, ignore_errors=True)


def sway(k: int, n: int) -> np.ndarray:
    """Device offsets for n sessions at tick k: 5 cm steps along y every half second."""
    return np.array([[0.0, 0.05 * ((k // 10 + i) % 2), 0.0] for i in range(n)])


# ---------------------------------------------------------------- part 1: cost split


def cost_split(url: str, size: int, sessions: int, ticks: int, warmup: int = 5) -> dict[str, float]:
    """CPU ms per session per tick for each stage, K slots moving, everything in one thread."""
    spec = parse_video(str(size), TASK.render)
    assert spec is not None
    client = redis.Redis.from_url(url)
    pool = PoolKeys("lift", "bench")
    cpu = dict.fromkeys(("physics", "render", "encode", "publish"), 0.0)
    frame_bytes = 0
    with VectorEnv(TASK, sessions, threads=2) as env:
        renderer = SlotRenderer(env.model, spec)
        encoders = [SessionEncoder(size, size, spec.bitrate) for _ in range(sessions)]
        home = np.array([env.ee_pose(s)[0] for s in range(sessions)])
        quat = np.array([env.ee_pose(s)[1] for s in range(sessions)])
        active = np.ones(sessions, dtype=bool)
        for k in range(warmup + ticks):
            measured = k >= warmup
            c0 = time.process_time()
            env.step(home + sway(k, sessions), quat, np.zeros(sessions), active)
            c1 = time.process_time()
            pipe = client.pipeline(transaction=False)
            for s in range(sessions):
                r0 = time.process_time()
                rgb = renderer.render(env.data[s])
                r1 = time.process_time()
                frame = encoders[s].encode(rgb, k * 4500)
                r2 = time.process_time()
                assert frame is not None
                pipe.xadd(
                    pool.frames(f"s{s}"),
                    {"d": frame.data, "key": b"1" if frame.keyframe else b"0"},
                    maxlen=FRAMES_MAXLEN,
                    approximate=True,
                )
                if measured:
                    cpu["render"] += r1 - r0
                    cpu["encode"] += r2 - r1
                    frame_bytes += len(frame.data)
            p0 = time.process_time()
            pipe.execute()
            p1 = time.process_time()
            if measured:
                cpu["physics"] += c1 - c0
                cpu["publish"] += p1 - p0
        renderer.close()
    per = {name: 1000 * v / (ticks * sessions) for name, v in cpu.items()}
    per["total"] = sum(per.values())
    per["kbps"] = frame_bytes * 8 / (ticks * sessions) / PERIOD_S / 1000
    return per


# ---------------------------------------------------------------- part 2: capacity


def attach(service: WorkerService, client: redis.Redis, slots: range) -> None:
    """Claim through the registry, as the gateway does: the worker publishes only for slots it holds."""
    registry = Registry(client)
    for i in slots:
        claim = registry.claim(service.pool, f"bench{i}", user="bench", device="script")
        assert claim.status == "assigned"


def write_commands(client: redis.Redis, pool: PoolKeys, n: int, k: int) -> None:
    now = time.time() * 1000
    offsets = sway(k, n)
    pipe = client.pipeline(transaction=False)
    for i in range(n):
        cmd = {
            "seq": k,
            "t_sent": now,
            "t_recv": now,
            "mode": "pose",
            "engaged": True,
            "pose": {"p": offsets[i].tolist(), "q": [1.0, 0.0, 0.0, 0.0]},
        }
        pipe.set(pool.cmd(f"bench{i}"), msgspec.json.encode(cmd))
    pipe.execute()


def run_ticks(service: WorkerService, client: redis.Redis, n: int, ticks: int, warmup: int = 20) -> dict:
    """The deadline schedule of `WorkerService.run`, measured: tick wall times, overruns, CPU."""
    times: list[float] = []
    overruns = 0
    deadline = time.monotonic()
    cpu0 = wall0 = 0.0
    for k in range(warmup + ticks):
        if k == warmup:
            cpu0, wall0 = time.process_time(), time.monotonic()
        write_commands(client, service.pool, n, service.tick)  # the gateway's job, outside the tick
        elapsed = service.step_once()
        if k >= warmup:
            times.append(elapsed)
        deadline += PERIOD_S
        delay = deadline - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            overruns += k >= warmup
            deadline = time.monotonic()
    ms = 1000 * np.array(times)
    return {
        "n": n,
        "mean": float(ms.mean()),
        "p50": float(np.percentile(ms, 50)),
        "p99": float(np.percentile(ms, 99)),
        "overruns": overruns / ticks,
        "rate_hz": ticks / (time.monotonic() - wall0),  # achieved: late ticks restart the schedule
        "cpu_per_session": 1000 * (time.process_time() - cpu0) / (ticks * n),
    }


def capacity(url: str, size: int, start: int, step: int, max_n: int, ticks: int) -> list[dict]:
    settings = dataclasses.replace(Settings.from_env(), redis_url=url, record=False)  # video only
    client = redis.Redis.from_url(url)
    service = WorkerService.build(settings, "lift", f"bench{size}", slots=max_n, threads=2, video=str(size))
    service.register()
    assert service.video is not None
    service.video.open()
    results = []
    attached = 0
    try:
        for n in range(start, max_n + 1, step):
            attach(service, client, range(attached, n))
            attached = n
            row = run_ticks(service, client, n, ticks)
            # Sustained: the tick rate actually achieved stays within 5% of 20 Hz, median tick in budget.
            row["ok"] = row["p50"] <= 1000 * PERIOD_S and row["rate_hz"] >= 0.95 / PERIOD_S
            results.append(row)
            print(
                f"  {size}² N={n:3d}: tick p50 {row['p50']:5.1f} ms  p99 {row['p99']:5.1f} ms  "
                f"overruns {100 * row['overruns']:4.1f}%  rate {row['rate_hz']:4.1f} Hz  "
                f"CPU/session {row['cpu_per_session']:.2f} ms",
                flush=True,
            )
            if not row["ok"] and len(results) > 1 and not results[-2]["ok"]:
                break  # two failures in a row: one can be a hiccup of this shared machine
    finally:
        service.video.close()
        service.env.close()
    return results


def plot(path: str, caps: dict[int, list[dict]]) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed: no plot")
        return
    fig, ax = plt.subplots(figsize=(6, 4))
    for size, rows in caps.items():
        ns = [r["n"] for r in rows]
        ax.plot(ns, [r["p50"] for r in rows], "o-", label=f"{size}² p50")
        ax.plot(ns, [r["p99"] for r in rows], "x--", label=f"{size}² p99")
    ax.axhline(1000 * PERIOD_S, color="k", lw=0.8, label="20 Hz period")
    ax.set(xlabel="sessions (video on)", ylabel="tick wall time (ms)", title="One worker, 2 physics threads")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    print(f"plot: {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[128, 256])
    parser.add_argument("--sessions", type=int, default=8, help="slots for the cost split")
    parser.add_argument("--ticks", type=int, default=40, help="measured ticks per point")
    parser.add_argument("--start", type=int, default=4, help="first N of the capacity search (half at 256²)")
    parser.add_argument("--step", type=int, default=2)
    parser.add_argument("--max-sessions", type=int, default=32)
    parser.add_argument("--plot", default="bench_video.png", help="PNG path ('' for none)")
    args = parser.parse_args()
    print(f"before: {load()}; LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS', 'default')}")
    with redis_server() as url:
        splits = {size: cost_split(url, size, args.sessions, args.ticks) for size in args.sizes}
        print(f"\nCPU ms per session per tick ({args.sessions} moving sessions, {args.ticks} ticks):")
        print("| size | physics | render | encode | publish | total | video kbps |")
        print("|---|---|---|---|---|---|---|")
        for size, c in splits.items():
            print(
                f"| {size}² | {c['physics']:.2f} | {c['render']:.2f} | {c['encode']:.2f} | "
                f"{c['publish']:.3f} | {c['total']:.2f} | {c['kbps']:.0f} |"
            )
        print("\ncapacity search (real WorkerService.step_once, deadline schedule):")
        caps: dict[int, list[dict]] = {}
        for size in args.sizes:
            start = args.start if size <= 128 else max(2, args.start // 2)
            caps[size] = capacity(url, size, start, args.step, args.max_sessions, args.ticks)
    print(
        "\n| size | sessions sustained at 20 Hz | p50 / p99 tick there (ms) | CPU/session (ms) | CPU bound |"
    )
    print("|---|---|---|---|---|")
    for size, rows in caps.items():
        good = [r for r in rows if r["ok"]]
        if good:
            r = good[-1]
            capped = " (search cap)" if r is rows[-1] else ""
            ticks = f"{r['p50']:.1f} / {r['p99']:.1f}"
            # What the cores would hold with nobody else on them: all of their time per tick.
            bound = int((os.cpu_count() or 1) * 1000 * PERIOD_S / r["cpu_per_session"])
            print(f"| {size}² | {r['n']}{capped} | {ticks} | {r['cpu_per_session']:.2f} | {bound} |")
        else:
            print(f"| {size}² | < {rows[0]['n']} | - | - | - |")
    print(f"\nafter: {load()}")
    if args.plot:
        plot(args.plot, caps)


if __name__ == "__main__":
    main()

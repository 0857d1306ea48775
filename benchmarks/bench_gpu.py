"""The GPU worker measured: render and encode cost per session, video sessions per GPU, Warp slots per GPU.

Part 1 renders (EGL, the task's full-quality spec on an NVIDIA device) and encodes (NVENC where it
opens) K moving Lift sessions at 128², 256² and 480p, and reports wall ms per frame per stage (the
work runs on the GPU, so process CPU time would miss it). Part 2 runs the real
`WorkerService.step_once` on the deadline schedule with 1, 2, 4, ... 64 attached video sessions
and prints the published table's columns: users, avg latency (mean tick: commands read -> every
session's frame published), median step (physics), peak VRAM (nvidia-smi, this process), peak RAM
(max RSS). Part 3 steps WarpEnv (MuJoCo Warp, CUDA) with growing slot counts and reports the most
Lift slots whose median tick (25 substeps + host sync) fits 50 ms.

Without an NVIDIA GL device it refuses (exit 3) unless --cpu, which runs parts 1 and 2 on this
node's backends with every row labelled CPU (part 3 needs CUDA). Backends follow the worker's
selection (`worker.backends`: COBALT_RENDER / COBALT_ENCODER / COBALT_ENGINE apply).

    python -m benchmarks.bench_gpu                              # on a GPU node: everything, one call
    python -m benchmarks.bench_gpu --cpu --sizes 128 --users 1 2 --ticks 10 --no-warp   # CPU smoke
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import resource
import shutil
import subprocess
import sys
import time

import numpy as np
import redis

from benchmarks.bench_video import attach, load, redis_server, run_ticks, sway
from protocol.settings import Settings
from worker import backends, probe
from worker.encode import SessionEncoder
from worker.engine import VectorEnv
from worker.render import SlotRenderer
from worker.service import WorkerService
from worker.tasks import RenderSpec, get_task

TASK = get_task("lift")
PERIOD_S = TASK.dt
SIZES = {"128": (128, 128), "256": (256, 256), "480p": (640, 480)}
USERS = (1, 2, 4, 8, 16, 32, 64)


def gpu_name() -> str:
    if shutil.which("nvidia-smi") is None:
        return ""
    out = subprocess.run(
        ["nvidia-smi", "--query-gpu=name,driver_version", "--format=csv,noheader"],
        capture_output=True,
        text=True,
        check=False,
        timeout=20,
    )
    return out.stdout.strip().splitlines()[0] if out.returncode == 0 and out.stdout.strip() else ""


def vram_mib() -> float | None:
    """GPU memory this process holds (nvidia-smi), MiB; None without nvidia-smi."""
    if shutil.which("nvidia-smi") is None:
        return None
    out = subprocess.run(
        ["nvidia-smi", "--query-compute-apps=pid,used_memory", "--format=csv,noheader,nounits"],
        capture_output=True,
        text=True,
        check=False,
        timeout=20,
    )
    used = 0.0
    for line in out.stdout.splitlines():
        pid, _, mib = line.partition(",")
        if pid.strip() == str(os.getpid()):
            used += float(mib)
    return used


def peak_ram_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB


def spec_for(selection: backends.Selection, size: str) -> RenderSpec:
    width, height = SIZES[size]
    return backends.render_spec(selection, dataclasses.replace(TASK.render, width=width, height=height))


# ---------------------------------------------------------------- part 1: per-session cost


def frame_cost(selection: backends.Selection, size: str, sessions: int, ticks: int) -> dict[str, float]:
    """Wall ms per session per frame: render (incl. readback) and encode, K moving sessions."""
    spec = spec_for(selection, size)
    wall = {"physics": 0.0, "render": 0.0, "encode": 0.0}
    nbytes = 0
    warmup = 5
    with VectorEnv(TASK, sessions, threads=2) as env:
        renderer = SlotRenderer(env.model, spec)
        encoders = [
            SessionEncoder(spec.width, spec.height, spec.bitrate, codec=selection.codec)
            for _ in range(sessions)
        ]
        home, quat = env.ee_poses(list(range(sessions)))
        active = np.ones(sessions, dtype=bool)
        for k in range(warmup + ticks):
            t0 = time.perf_counter()
            env.step(home + sway(k, sessions), quat, np.zeros(sessions), active)
            t1 = time.perf_counter()
            r = e = 0.0
            for s in range(sessions):
                a = time.perf_counter()
                rgb = renderer.render(env.data[s])
                b = time.perf_counter()
                frame = encoders[s].encode(rgb, k * 4500)
                c = time.perf_counter()
                r, e = r + b - a, e + c - b
                nbytes += len(frame.data) if frame is not None and k >= warmup else 0
            if k >= warmup:
                wall["physics"] += t1 - t0
                wall["render"] += r
                wall["encode"] += e
        renderer.close()
    out = {name: 1000 * v / (ticks * sessions) for name, v in wall.items()}
    out["kbps"] = nbytes * 8 / (ticks * sessions) / PERIOD_S / 1000
    return out


# ---------------------------------------------------------------- part 2: sessions per GPU


class _TimedStep:
    """Wraps the engine's step to time physics alone (the median step column)."""

    def __init__(self, env: VectorEnv) -> None:
        self.env, self.inner, self.times = env, env.step, []  # type: ignore[var-annotated]

    def __call__(self, *args: object) -> None:
        t0 = time.perf_counter()
        self.inner(*args)  # type: ignore[arg-type]
        self.times.append(time.perf_counter() - t0)


def sessions_table(url: str, size: str, users: list[int], ticks: int) -> list[dict]:
    settings = dataclasses.replace(Settings.from_env(), redis_url=url, record=False)
    client = redis.Redis.from_url(url)
    width, height = SIZES[size]
    service = WorkerService.build(
        settings, "lift", f"gpu{size}", slots=max(users), threads=2, video=f"{width}x{height}"
    )
    service.register()
    assert service.video is not None
    service.video.open()
    timer = _TimedStep(service.env)
    service.env.step = timer  # type: ignore[method-assign]
    rows, attached, peak_vram = [], 0, 0.0
    try:
        for n in users:
            attach(service, client, range(attached, n))
            attached = n
            timer.times.clear()
            row = run_ticks(service, client, n, ticks)
            vram = vram_mib()
            peak_vram = max(peak_vram, vram or 0.0)
            row.update(
                users=n,
                avg_ms=row["mean"],
                step_ms=1000 * float(np.median(timer.times)) if timer.times else float("nan"),
                vram=peak_vram if vram is not None else None,
                ram=peak_ram_mib(),
                ok=row["p50"] <= 1000 * PERIOD_S and row["rate_hz"] >= 0.95 / PERIOD_S,
            )
            rows.append(row)
            print(
                f"  {size} users={n:3d}: avg {row['avg_ms']:6.1f} ms  step {row['step_ms']:6.2f} ms  "
                f"rate {row['rate_hz']:4.1f} Hz",
                flush=True,
            )
            if not row["ok"] and len(rows) > 1 and not rows[-2]["ok"]:
                break  # two in a row past the budget: more users only take longer
    finally:
        service.video.close()
        service.env.close()
    return rows


# ---------------------------------------------------------------- part 3: Warp slots per GPU


def warp_slots(device: str, counts: list[int], ticks: int) -> list[dict]:
    from worker.warp_engine import WarpEnv

    rows = []
    for n in counts:
        with WarpEnv(TASK, n, device=device) as env:
            slots = list(range(n))
            home, quat = env.ee_poses(slots)
            active = np.ones(n, dtype=bool)
            times = []
            for k in range(5 + ticks):  # the first ticks compile and capture the graph
                t0 = time.perf_counter()
                env.step(home + sway(k, n), quat, np.zeros(n), active)
                if k >= 5:
                    times.append(time.perf_counter() - t0)
        p50 = 1000 * float(np.median(times))
        rows.append({"slots": n, "p50": p50, "ok": p50 <= 1000 * PERIOD_S, "vram": vram_mib()})
        print(f"  warp slots={n:5d}: tick p50 {p50:7.2f} ms", flush=True)
        if p50 > 1000 * PERIOD_S:
            break
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cpu", action="store_true", help="without an NVIDIA GL device: CPU rows only")
    parser.add_argument("--sizes", nargs="+", default=list(SIZES), choices=list(SIZES))
    parser.add_argument("--users", type=int, nargs="+", default=list(USERS))
    parser.add_argument("--table-size", default="256", choices=list(SIZES), help="video size of part 2")
    parser.add_argument("--sessions", type=int, default=8, help="moving sessions of part 1")
    parser.add_argument("--ticks", type=int, default=60, help="measured ticks per row")
    parser.add_argument("--no-warp", action="store_true", help="skip part 3")
    parser.add_argument("--warp-slots", type=int, nargs="+", default=[64, 128, 256, 512, 1024, 2048, 4096])
    args = parser.parse_args(argv)

    selection = probe.choose(max(args.users), video=True)
    gpu = gpu_name()
    if not selection.gpu_render and not args.cpu:
        print(
            "bench_gpu: no NVIDIA GL device here (" + selection.render.reason + "); nothing to measure.\n"
            "Run it on a GPU node, or pass --cpu for the CPU rows (labelled CPU).",
            file=sys.stderr,
        )
        return 3
    where = f"GPU {gpu}" if selection.gpu_render else f"CPU ({os.cpu_count()} cores), not a GPU"
    print(f"# bench_gpu on {where}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"# backends: {selection.describe()}")
    print(f"# before: {load()}")
    label = "GPU" if selection.gpu_render else "CPU"

    print(f"\nPart 1: wall ms per session per frame ({args.sessions} moving sessions, {args.ticks} ticks)")
    print("| device | size | render | encode | physics | video kbps |")
    print("|---|---|---|---|---|---|")
    for size in args.sizes:
        c = frame_cost(selection, size, args.sessions, args.ticks)
        print(
            f"| {label} | {size} | {c['render']:.2f} | {c['encode']:.2f} | {c['physics']:.2f} "
            f"| {c['kbps']:.0f} |",
            flush=True,
        )

    with redis_server() as url:
        print(f"\nPart 2: video sessions at 20 Hz, {args.table_size}, one worker process")
        rows = sessions_table(url, args.table_size, sorted(args.users), args.ticks)
    print(
        "| device | users | avg latency (ms) | median step (ms) | peak VRAM (MiB) | peak RAM (MiB) "
        "| 20 Hz held |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        vram = f"{r['vram']:.0f}" if r["vram"] is not None else "n/a (no nvidia-smi)"
        print(
            f"| {label} | {r['users']} | {r['avg_ms']:.1f} | {r['step_ms']:.2f} | {vram} | {r['ram']:.0f} | "
            f"{'yes' if r['ok'] else 'no'} |"
        )

    if args.no_warp:
        print("\nPart 3: skipped (--no-warp)")
    elif not selection.warp_device.startswith("cuda") and not _warp_cuda():
        print("\nPart 3: not run: Warp sees no CUDA device (Warp's CPU device is for correctness only)")
    else:
        print("\nPart 3: MuJoCo Warp slots for Lift at 20 Hz (tick = 25 substeps + host sync)")
        wrows = warp_slots(f"cuda:{selection.egl_device or 0}", args.warp_slots, args.ticks)
        held = [r["slots"] for r in wrows if r["ok"]]
        print("| device | slots | tick p50 (ms) |\n|---|---|---|")
        for r in wrows:
            print(f"| {gpu} | {r['slots']} | {r['p50']:.2f} |")
        print(f"Warp slots per GPU at 20 Hz: {max(held) if held else '< ' + str(wrows[0]['slots'])}")
    print(f"\n# after: {load()}")
    return 0


def _warp_cuda() -> bool:
    version, cuda, _ = probe.probe_warp()
    return version is not None and cuda


if __name__ == "__main__":
    sys.exit(main())

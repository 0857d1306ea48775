"""Worker tick time for N slots beside raw stepping of the same N MjData, in one run.

"raw" steps N MjData of the task's model with the engine's thread-pool chunking and nothing else,
through the same motion as the worker: before each worker tick it copies every slot's MjData
(untimed), then steps those copies with the controls the worker just set (`MirroredRaw`). So raw
does exactly the worker's physics (same contacts, same solver warm start; its qpos afterwards equals
the worker's bit for bit, checked every tick) and the overhead is like for like. (Until 2026-12-15 raw
stepped the arm at rest while the worker moved it, so the worker could come out faster than raw.)
"worker" is `WorkerService.step_once()` against a real Redis: read control + N latest commands
(one pipeline), controllers, recorded-action encoding, IK, stepping, N state XADDs (one pipeline).
"worker+rec" adds demonstration recording (journal per slot). Scripted engaged pose commands move
every slot on its own circle; they are written between ticks, outside the timing. The three run one
tick each in turn, so all of them see the same load of this shared machine. "tick CPU" is the tick
thread's own CPU time per tick (`time.thread_time`: its Python and syscalls, not the stepping
threads' physics nor the waits), the serial part of the worker's overhead; other processes on the
machine slow it far less than they do wall time.

    python -m benchmarks.bench_worker_tick --ticks 200 --plot docs/bench_worker_tick.png
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np
import redis

from cobalt.up import Platform, start_redis
from protocol.keys import CONTROL_MAXLEN, PoolKeys
from protocol.messages import Pose, SessionCommand, session_command_encoder
from protocol.registry import Registry
from protocol.settings import Settings
from protocol.streams import ControlMessage
from worker.service import WorkerService
from worker.tasks import get_task

SLOT_COUNTS = (1, 8, 16, 32, 64)


class MirroredRaw:
    """Raw stepping of the worker's own motion: copies of its slots, stepped with its controls."""

    def __init__(self, model: mujoco.MjModel, n: int, substeps: int, threads: int) -> None:
        self.model, self.substeps, self.n = model, substeps, n
        self.datas = [mujoco.MjData(model) for _ in range(n)]
        self.threads = max(1, threads)
        split = np.array_split(np.arange(n), self.threads)
        self.chunks = [[self.datas[i] for i in c] for c in split if c.size]
        self.pool = ThreadPoolExecutor(self.threads)
        self.mismatches = 0  # ticks whose raw qpos differed from the worker's (expected: 0)

    def copy_from(self, worker: list[mujoco.MjData]) -> None:
        """Untimed: every slot as the worker has it before its tick (state, warm start, everything)."""
        for dst, src in zip(self.datas, worker, strict=True):
            mujoco.mj_copyData(dst, self.model, src)

    def _run(self, chunk: list[mujoco.MjData]) -> None:
        for d in chunk:
            mujoco.mj_step(self.model, d, nstep=self.substeps)

    def tick(self, worker: list[mujoco.MjData]) -> float:
        """Step the copies with the controls the worker applied this tick; seconds the stepping took."""
        for dst, src in zip(self.datas, worker, strict=True):
            dst.ctrl[:] = src.ctrl
        t0 = time.perf_counter()
        if self.threads > 1 and self.n > 1:
            for f in [self.pool.submit(self._run, c) for c in self.chunks]:
                f.result()
        else:
            self._run(self.datas)
        elapsed = time.perf_counter() - t0
        if any(not np.array_equal(d.qpos, w.qpos) for d, w in zip(self.datas, worker, strict=True)):
            self.mismatches += 1
        return elapsed

    def close(self) -> None:
        self.pool.shutdown()


class BenchWorker:
    """A real WorkerService with N sessions claimed through the registry and scripted commands."""

    def __init__(self, url: str, n: int, threads: int, record: bool, data_dir: str, name: str) -> None:
        """`name` and `n` make the pool (region): each slot count gets a fresh pool, so no session
        is still held by the worker of an earlier slot count (which left it that many slots short)."""
        name = f"{name}{n}"
        self.client = redis.Redis.from_url(url)
        settings = Settings(redis_url=url, record=record, data_dir=data_dir, run="bench")
        self.service = WorkerService.build(
            settings, "lift", name, n, threads=threads, worker_id=f"bench-{name}"
        )
        self.service.register()
        self.pool = PoolKeys("lift", name)
        registry = Registry(self.client)
        self.sessions = [f"s{i}" for i in range(n)]
        self.slot_of: dict[str, int] = {}
        for sid in self.sessions:
            claim = registry.claim(self.pool, sid)
            assert claim.status == "assigned"
            self.slot_of[sid] = claim.slot

    def end_episodes(self, k: int, every: int) -> None:
        """Untimed: end the episode of the sessions whose turn it is at tick k (each one every
        `every` ticks, staggered), as the gateway does for an operator's `end` - the recorder then
        writes the demo on its thread while the ticks go on."""
        n = len(self.sessions)
        for i, sid in enumerate(self.sessions):
            if (k + i * every // n) % every == every - 1:
                msg = ControlMessage("end", self.slot_of[sid], sid)
                self.client.xadd(self.pool.control(self.service.id), msg.fields(), maxlen=CONTROL_MAXLEN)

    def write_commands(self, k: int) -> None:
        """This tick's commands (the gateway's job, untimed)."""
        now, n = time.time() * 1000, len(self.sessions)
        cmds = {}
        for i, sid in enumerate(self.sessions):
            a = 2 * math.pi * (k / 40 + i / n)
            pose = Pose(p=[0.05 * math.cos(a), 0.05 * math.sin(a), 0.0], q=[1.0, 0.0, 0.0, 0.0])
            cmd = SessionCommand(seq=k + 1, t_sent=now, t_recv=now, mode="pose", pose=pose, engaged=True)
            cmds[self.pool.cmd(sid)] = session_command_encoder.encode(cmd)
        self.client.mset(cmds)

    def tick(self, k: int) -> float:
        """Write this tick's commands (untimed), then time one `step_once`."""
        self.write_commands(k)
        return self.service.step_once()

    def close(self) -> None:
        if self.service.recorder is not None:
            self.service.recorder.close()
        self.service.env.close()


def interleaved(url: str, n: int, ticks: int, threads: int, warmup: int = 10) -> dict[str, list[float]]:
    """The worker, raw stepping of its motion, the worker with recording: one tick of each in turn."""
    with tempfile.TemporaryDirectory() as data_dir:
        plain = BenchWorker(url, n, threads, False, data_dir, "plain")
        rec = BenchWorker(url, n, threads, True, data_dir, "rec")
        env = plain.service.env
        raw = MirroredRaw(env.model, n, plain.service.task.substeps, threads)
        times: dict[str, list[float]] = {"raw": [], "worker": [], "rec": [], "worker_cpu": [], "rec_cpu": []}
        for k in range(warmup + ticks):
            if k == warmup:  # the attach ticks reset slots after the copy: count from here
                raw.mismatches = 0
                served = (plain.service.core.used, rec.service.core.used)
                if served != (n, n):
                    raise RuntimeError(f"{n} slots but the workers serve {served} sessions")
            plain.write_commands(k)
            raw.copy_from(env.data)
            cpu0 = time.thread_time()
            sample = {"worker": plain.service.step_once()}
            sample["worker_cpu"] = time.thread_time() - cpu0
            sample["raw"] = raw.tick(env.data)
            rec.write_commands(k)
            cpu0 = time.thread_time()
            sample["rec"] = rec.service.step_once()
            sample["rec_cpu"] = time.thread_time() - cpu0
            if k >= warmup:
                for key, value in sample.items():
                    times[key].append(value)
        if raw.mismatches:
            print(f"warning: raw stepping diverged from the worker on {raw.mismatches} tick(s)")
        raw.close()
        plain.close()
        rec.close()
    return times


def ms(times: list[float], q: float) -> float:
    return float(np.percentile(times, q)) * 1e3


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=200)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--slots", type=int, nargs="*", default=list(SLOT_COUNTS))
    parser.add_argument("--plot", help="write a PNG of tick time against slots")
    args = parser.parse_args(argv)
    task = get_task("lift")
    platform = Platform()
    url = start_redis(platform)
    rows = []
    try:
        print(
            f"task=lift timestep=0.002 substeps={task.substeps} (one 20 Hz tick = 50 ms) "
            f"threads={args.threads} ticks={args.ticks} cpus={os.cpu_count()} load={os.getloadavg()[0]:.2f}"
        )
        header = (
            f"{'N':>3} | {'raw p50':>8} {'raw p99':>8} | {'worker p50':>10} {'p99':>7} {'overhead':>8} | "
            f"{'worker+rec p50':>14} {'p99':>7} {'overhead':>8} | {'fits 50 ms':>10} | "
            f"{'tick CPU':>8} {'+rec':>6}"
        )
        print(header)
        print("-" * len(header))
        for n in args.slots:
            t = interleaved(url, n, args.ticks, args.threads)
            raw, plain, rec = t["raw"], t["worker"], t["rec"]
            row = {"n": n, "raw": raw, "worker": plain, "rec": rec}
            rows.append(row)
            over = ms(plain, 50) / ms(raw, 50) - 1
            over_rec = ms(rec, 50) / ms(raw, 50) - 1
            fits = "yes" if ms(rec, 99) < 50 else "no"
            print(
                f"{n:>3} | {ms(raw, 50):>8.2f} {ms(raw, 99):>8.2f} | "
                f"{ms(plain, 50):>10.2f} {ms(plain, 99):>7.2f} "
                f"{over:>8.0%} | {ms(rec, 50):>14.2f} {ms(rec, 99):>7.2f} {over_rec:>8.0%} | {fits:>10} | "
                f"{ms(t['worker_cpu'], 50):>8.2f} {ms(t['rec_cpu'], 50):>6.2f}",
                flush=True,
            )
        print("(ms per tick; overhead = worker p50 / raw p50 - 1; tick CPU: the tick thread's own, p50)")
    finally:
        platform.stop()
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        ns = [r["n"] for r in rows]
        fig, ax = plt.subplots(figsize=(6, 4))
        for key, label in (
            ("raw", "raw stepping"),
            ("worker", "worker tick"),
            ("rec", "worker tick + recording"),
        ):
            ax.errorbar(
                ns,
                [ms(r[key], 50) for r in rows],
                yerr=[[0] * len(rows), [ms(r[key], 99) - ms(r[key], 50) for r in rows]],
                marker="o",
                capsize=3,
                label=f"{label} (p50, bar to p99)",
            )
        ax.axhline(50, color="grey", ls="--", lw=1, label="20 Hz budget")
        ax.set_xlabel("slots per worker process")
        ax.set_ylabel("ms per tick")
        ax.set_title("Cobalt worker tick vs raw MuJoCo stepping (2 cores)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"plot: {args.plot}")


if __name__ == "__main__":
    main()

"""One load-test run: start (or reach) a platform, drive N synthetic clients, measure, aggregate.

Measurement window: from the moment every client that can get a slot has one (or ramp + 5 s) to
just before the clients leave. Client-side latency samples, worker tick histograms, CPU time and
Redis INFO counters are all taken over that window; message counts and assignment times cover the
whole run (joins happen during the ramp).
"""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing as mp
import os
import queue
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import redis

from loadtest import profile, prom
from loadtest.client import ClientConfig, process_main
from loadtest.platform import LocalPlatform
from loadtest.stats import bucket_delta, histogram_quantile, merge_buckets, summarize
from protocol.bus import connect
from protocol.keys import PoolKeys
from protocol.registry import Registry

CLIENTS_PER_PROC = 64
GENERATOR_WARN = 0.8  # a client process above this fraction of a core may be the bottleneck
TICK = "cobalt_worker_tick_seconds"
OVERRUNS = "cobalt_worker_tick_overruns"
GW_MESSAGES = "cobalt_gateway_messages_received"
VIDEO_BYTES = "cobalt_worker_video_bytes"
STEP_CPU = "cobalt_worker_step_cpu_seconds"


@dataclass
class RunOptions:
    clients: int = 16
    url: str = ""  # empty: start a local platform
    redis_url: str = ""  # with --url: where to read frames and pool status (optional)
    task: str = "lift"
    region: str = "local"
    duration: float = 10.0
    rate: float = 20.0
    video: bool = False
    video_size: str = "128"
    workers: int = 0  # 0: ceil(clients / slots)
    slots: int = 0  # 0: min(clients, 64)
    threads: int = 2
    churn: float = 0.0
    mode: str = "mixed"
    reach: str = "object"  # object: episodes aim at the task's first object; random: at a random point
    procs: int = 0  # 0: auto
    ramp: float = -1.0  # <0: auto
    chaos: str = ""  # "worker": SIGKILL worker 0 mid-run; "redis": restart Redis mid-run
    record: bool = False
    seed: int = 1
    progress: bool = True
    per_session_workers: bool = False  # the non-vectorized baseline: one 1-slot worker per client
    gateway_source: str = ""  # a folder with other gateway/ and protocol/ packages (benchmarks' baseline)
    source: str = ""  # a checkout the gateway and workers run from (gateway_source wins for the gateway)
    profile: str = ""  # a folder: py-spy samples the gateway and workers over the window (loadtest.profile)
    extra: dict[str, Any] = field(default_factory=dict)

    def resolved(self) -> RunOptions:
        o = RunOptions(**asdict(self))
        if o.per_session_workers:
            o.slots, o.workers = 1, o.clients
        o.slots = o.slots or max(1, min(o.clients, 64))
        o.workers = o.workers or max(1, math.ceil(o.clients / o.slots))
        o.procs = o.procs or max(1, min(os.cpu_count() or 1, math.ceil(o.clients / CLIENTS_PER_PROC)))
        o.procs = min(o.procs, o.clients)
        if o.ramp < 0:
            o.ramp = min(5.0, max(1.0, o.clients / 64), o.duration / 4)
        return o


Disturb = Callable[
    [LocalPlatform, float | None], None
]  # ~10x/s: seconds into the window; None: undo, it ends


def physics_settings(task: str) -> dict[str, Any]:
    """Timestep and substeps of the task as the worker builds it (a subprocess: no worker import)."""
    code = (
        "import json,os,sys; from worker.tasks import get_task, with_timestep; t=get_task(sys.argv[1]);"
        "dt=float(os.environ.get('COBALT_PHYSICS_TIMESTEP') or 0); t=with_timestep(t, dt) if dt else t;"
        "m=t.build_model();"
        "print(json.dumps({'timestep_s': m.opt.timestep, 'substeps': t.substeps, 'rate_hz': t.hz}))"
    )
    try:
        out = subprocess.run(
            [sys.executable, "-c", code, task],
            capture_output=True,
            text=True,
            timeout=60,
            env=dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl")),
        )
        return json.loads(out.stdout.strip().splitlines()[-1])
    except (OSError, ValueError, IndexError, subprocess.SubprocessError):
        return {"note": "could not read the task's physics settings"}


class Progress:
    """The live line on stderr: assigned/queued, msgs/s, p50 client→gateway latency, generator CPU."""

    def __init__(self, n: int, enabled: bool) -> None:
        self.n, self.enabled = n, enabled
        self.latest: dict[int, dict[str, Any]] = {}
        self.last_total, self.last_t = 0, time.time()
        self.rate = 0.0

    def update(self, item: dict[str, Any]) -> None:
        self.latest[item["proc"]] = item

    @property
    def assigned(self) -> int:
        return sum(p["assigned"] for p in self.latest.values())

    def show(self, t_rel: float) -> None:
        total = sum(p["sent"] + p["received"] for p in self.latest.values())
        now = time.time()
        self.rate = (total - self.last_total) / max(1e-6, now - self.last_t)
        self.last_total, self.last_t = total, now
        if not self.enabled:
            return
        lat = [p["c2g_p50"] for p in self.latest.values() if not math.isnan(p["c2g_p50"])]
        p50 = f"{sorted(lat)[len(lat) // 2]:.1f} ms" if lat else "-"
        cpu = max((p["cpu"] for p in self.latest.values()), default=0.0)
        queued = sum(p["queued"] for p in self.latest.values())
        sys.stderr.write(
            f"\r[{t_rel:5.1f}s] assigned {self.assigned}/{self.n} queued {queued} "
            f"msgs/s {self.rate:7.0f} c2g p50 {p50} gen cpu {cpu:.0%}   "
        )
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def run_load(
    opts: RunOptions, disturb: Disturb | None = None, platform: LocalPlatform | None = None
) -> dict[str, Any]:
    """Run one scenario end to end; returns the result document (see report.run_markdown).

    `platform`: a started LocalPlatform to drive (and leave running), e.g. one a Prometheus scrapes;
    its workers and slots must be those of `opts`."""
    o = opts.resolved()
    if platform is not None:
        return _drive(o, platform, disturb)
    if not o.url:
        workers = o.workers + (1 if o.chaos == "worker" else 0)  # spare capacity to re-home onto
        platform = LocalPlatform(
            workers=workers,
            slots=o.slots,
            threads=o.threads,
            task=o.task,
            region=o.region,
            video=o.video_size if o.video else "off",
            record=o.record,
            gateway_source=o.gateway_source or o.source,
            worker_source=o.source,
        ).start()
    try:
        return _drive(o, platform, disturb)
    finally:
        if platform is not None:
            platform.stop()


def _window_counters(platform: LocalPlatform | None) -> dict[str, Any]:
    if platform is None:
        return {}
    return {
        "t": time.time(),
        "cpu": platform.cpu_s(),
        "redis": platform.redis_info(),
        "workers": platform.scrape_workers(),
        "gateway": platform.scrape_gateway(),
    }


def _drive(o: RunOptions, platform: LocalPlatform | None, disturb: Disturb | None) -> dict[str, Any]:
    url = o.url or (platform.ws_url if platform else "")
    redis_url = o.redis_url or (platform.redis_url if platform else "")
    pool = PoolKeys(o.task, o.region)
    registry = Registry(connect(redis_url)) if redis_url else None
    capacity = o.workers * o.slots if platform else o.clients
    idle: dict[str, Any] = {}
    if platform is not None:  # fixed costs, before any client: the capacity model's intercept
        a = _window_counters(platform)
        time.sleep(1.5)
        idle = _rates(a, _window_counters(platform), sessions=0)
    gw_start = platform.scrape_gateway() if platform else None

    ctx = mp.get_context("spawn")
    window = ctx.Value("d", 1e18)
    progress_q, results_q = ctx.Queue(), ctx.Queue()
    t0 = time.time()
    deadline = t0 + o.duration
    cfg = ClientConfig(
        url=url,
        task=o.task,
        region=o.region,
        rate_hz=o.rate,
        mode=o.mode,
        reach=o.reach,
        churn=o.churn,
        video=o.video,
        redis_url=redis_url if o.video else "",
        deadline=deadline,
        ramp_s=o.ramp,
        seed=o.seed,
    )
    shares = [list(range(i, o.clients, o.procs)) for i in range(o.procs)]
    procs = [
        ctx.Process(target=process_main, args=(share, cfg, window, progress_q, results_q, i), daemon=True)
        for i, share in enumerate(shares)
    ]
    for p in procs:
        p.start()

    bar = Progress(o.clients, o.progress)
    start: dict[str, Any] = {}
    end: dict[str, Any] = {}
    chaos: dict[str, Any] | None = {"state": "armed", "kind": o.chaos} if o.chaos else None
    samplers: list[profile.Sampler] = []
    last_show = 0.0
    want = min(o.clients, capacity)
    while time.time() < deadline - 0.6:
        with contextlib.suppress(queue.Empty):
            bar.update(progress_q.get(timeout=0.1))
        now = time.time()
        if not start and (bar.assigned >= want or now > t0 + o.ramp + 5.0):
            start = _window_counters(platform)
            start["t"] = now
            window.value = now * 1000.0
            if o.profile and platform is not None:
                targets = {s.name: s.proc.pid for s in platform.services if s.name != "redis"}
                samplers = profile.start(targets, deadline - 1.5 - now, Path(o.profile))
        if start and disturb is not None and platform is not None:
            disturb(platform, now - start["t"])
        if chaos is not None and start and platform is not None and registry is not None:
            _chaos_step(chaos, platform, registry, pool, now - start["t"], (deadline - start["t"]) / 2)
        if platform is not None and now - last_show >= 1.0:
            platform.sample_vram()
        if now - last_show >= 1.0:
            bar.show(now - t0)
            last_show = now
    if disturb is not None and platform is not None:
        disturb(platform, None)
    if not start:
        start = _window_counters(platform)
        start["t"] = time.time()
        window.value = start["t"] * 1000.0
    end = _window_counters(platform)
    end["t"] = time.time()
    peak_rss = platform.peak_rss() if platform else {}
    results = []
    for _ in procs:
        try:
            results.append(results_q.get(timeout=max(30.0, o.clients * 0.1)))
        except queue.Empty:
            results.append({"proc": -1, "error": "no result (timeout)", "clients": []})
    for p in procs:
        p.join(10)
        if p.is_alive():
            p.kill()
    while True:  # drain, so no feeder thread blocks interpreter exit
        try:
            progress_q.get_nowait()
        except queue.Empty:
            break
    bar.done()
    time.sleep(0.3)  # let the gateway count the last leaves
    gw_end = platform.scrape_gateway() if platform else None
    doc = aggregate(o, results, start, end, idle, peak_rss, platform, gw_start, gw_end, chaos, registry, pool)
    if samplers:
        doc["profile"] = profile.finish(samplers)
        doc["warnings"].append("profiled run (py-spy --native pauses each process per sample): CPU is high")
    return doc


def _chaos_step(
    st: dict[str, Any], platform: LocalPlatform, registry: Registry, pool: PoolKeys, t: float, at: float
) -> None:
    """Kill worker 0 (or restart Redis) halfway through the window; time until every session it
    disturbed is served again."""
    try:
        status = registry.status(pool)
    except redis.RedisError:
        return  # Redis is restarting: recovery is measured once it answers
    if st["state"] == "armed" and t >= at:
        st["used_before"] = status.used
        st["t_kill"] = time.time()
        st["state"] = "killed"
        if st["kind"] == "redis":
            st["worker"], st["worker_sessions"], st["pid"] = "redis", status.used, 0
            platform.restart_redis()
            return
        victim = platform.by_prefix("worker-")[0]
        st["worker_sessions"] = next((w.used for w in status.workers if w.alive), 0)
        st["pid"] = platform.signal_worker(0, signal.SIGKILL)
        st["worker"] = victim.name
    elif st["state"] == "killed":
        st["sessions_lost"] = max(0, st["used_before"] - status.used)  # 0 once every session is back
        alive = [w for w in status.workers if w.alive]
        gone = st["kind"] == "redis" or len(alive) < len(platform.services) - 2
        if status.used >= st["used_before"] and status.queued == 0 and gone:
            st["recovery_s"] = time.time() - st["t_kill"]
            st["state"] = "recovered"


def _rates(a: dict[str, Any], b: dict[str, Any], sessions: int) -> dict[str, Any]:
    """CPU cores per service and Redis rates between two counter snapshots."""
    if "cpu" not in a or "cpu" not in b:  # against a running platform (--url) there are no counters
        return {}
    dt = b["t"] - a["t"]
    cores = {k: (b["cpu"][k] - a["cpu"].get(k, 0.0)) / dt for k in b["cpu"]}
    red = {k: (b["redis"][k] - a["redis"][k]) / dt for k in b["redis"]}
    return {"seconds": dt, "cores": cores, "redis_per_s": red, "sessions": sessions}


def aggregate(
    o: RunOptions,
    results: list[dict[str, Any]],
    start: dict[str, Any],
    end: dict[str, Any],
    idle: dict[str, Any],
    peak_rss: dict[str, int],
    platform: LocalPlatform | None,
    gw_start: prom.Scrape | None,
    gw_end: prom.Scrape | None,
    chaos: dict[str, Any] | None,
    registry: Registry | None,
    pool: PoolKeys,
) -> dict[str, Any]:
    clients = [c for r in results for c in r.get("clients", [])]
    sent: Counter[str] = Counter()
    received: Counter[str] = Counter()
    errors: Counter[str] = Counter()
    for c in clients:
        sent.update(c["sent"])
        received.update(c["received"])
        errors.update(c["errors"])
    for r in results:
        if "error" in r:
            errors[f"process:{r['error']}"] += 1
    window_s = max(1e-6, end.get("t", 0.0) - start.get("t", 0.0))
    served = sum(c["served"] for c in clients)
    doc: dict[str, Any] = {
        "kind": "run",
        "config": {**asdict(o), "capacity": o.workers * o.slots, "local_platform": platform is not None},
        "physics": physics_settings(o.task) if platform else {"note": "remote platform: not known here"},
        "window_s": window_s,
        "window_t": [start.get("t"), end.get("t")],  # Unix s: to line the window up with scraped data
        "clients": {
            "n": o.clients,
            "assigned": sum(c["assigned"] for c in clients),
            "served": served,
            "reported": len(clients),
            "modes": dict(Counter(c["mode"] for c in clients)),
        },
        "latency_ms": {
            k: summarize(x for c in clients for x in c[k]).as_dict()
            for k in ("c2g_ms", "e2e_ms", "frame_ms", "assign_ms", "queue_wait_ms")
        },
        "messages": {
            "sent": dict(sent),
            "sent_total": sum(sent.values()),
            "received": dict(received),
            "received_total": sum(received.values()),
            "dropped": sum(c["dropped"] for c in clients),
            "bytes_sent": sum(c["bytes_sent"] for c in clients),
            "bytes_received": sum(c["bytes_received"] for c in clients),
            "frames": sum(c["frames"] for c in clients),
        },
        "errors": dict(errors),
        "episodes": {
            "ended": sum(c["episodes"] for c in clients),
            "success": sum(c["successes"] for c in clients),
            "succeeded": sum(c["succeeded"] for c in clients),  # seen in states (recording on or off)
        },
        "generator": [
            {k: r.get(k) for k in ("proc", "pid", "cpu_fraction", "cpu_peak_fraction", "wall_s")}
            for r in results
        ],
        "warnings": [],
    }
    if gw_start is not None and gw_end is not None:
        doc["messages"]["gateway_received"] = gw_end.counter(GW_MESSAGES) - gw_start.counter(GW_MESSAGES)
    _worker_section(doc, start, end)
    rates = _rates(start, end, served)
    if rates:
        clients_cores = sum(r.get("cpu_fraction") or 0.0 for r in results)
        physics = doc["worker"].get("step_cpu_s")
        doc["cpu_per_session"] = cpu_per_session(
            rates["cores"], clients_cores, None if physics is None else physics / rates["seconds"], served
        )
        doc["cost"] = {
            "window": rates,
            "idle": idle,
            "client_bytes_per_s": {
                "sent": doc["messages"]["bytes_sent"] / max(o.duration, 1e-6),
                "received": doc["messages"]["bytes_received"] / max(o.duration, 1e-6),
            },
        }
    doc["memory"] = {
        "peak_rss_bytes": peak_rss,
        "peak_vram_bytes": (platform.vram_peak or None) if platform else None,
    }
    if registry is not None:
        st = registry.status(pool)
        doc["pool_at_end"] = {"workers": len(st.workers), "used": st.used, "queued": st.queued}
    if chaos is not None:
        chaos.pop("state", None) if "recovery_s" in chaos else None
        doc["chaos"] = {**chaos, "released_messages": received.get("released", 0)}
    for r in results:
        if (r.get("cpu_peak_fraction") or 0) > GENERATOR_WARN:
            doc["warnings"].append(
                f"client process {r['proc']} used {r['cpu_peak_fraction']:.0%} of a core at "
                "peak: the load generator may be the bottleneck (raise --procs)"
            )
    if served < min(o.clients, o.workers * o.slots):
        doc["warnings"].append(f"only {served}/{o.clients} clients received state")
    return doc


def cpu_per_session(
    cores: dict[str, float], clients_cores: float, physics_cores: float | None, sessions: int
) -> dict[str, Any]:
    """Millicores per served session of each part of the platform, and the overhead ratio.

    `cores`: CPU cores per service over the window (redis, gateway, worker-<i>); `physics_cores`: the
    workers' CPU while stepping the engine (`cobalt_worker_step_cpu_seconds`); `worker-<i>:demo_writer`
    the part of a worker's that its demo-writing child spent (`demo_writing`, within `workers`).
    overhead = what the platform (gateway, workers, Redis) spends beyond physics, as a fraction of
    physics: the one number the issue's goal (<= 30 %) is about. The load generator (clients) is
    listed, never counted."""
    n = max(sessions, 1)
    workers = sum(v for k, v in cores.items() if k.startswith("worker") and ":" not in k)
    platform = workers + cores.get("gateway", 0.0) + cores.get("redis", 0.0)
    m = {
        "gateway": cores.get("gateway", 0.0),
        "workers": workers,
        "demo_writing": sum(v for k, v in cores.items() if k.endswith(":demo_writer")),  # of workers
        "redis": cores.get("redis", 0.0),
        "clients": clients_cores,
        "platform": platform,
    }
    out: dict[str, Any] = {f"{k}_mcores": v * 1000 / n for k, v in m.items()}
    out["sessions"] = sessions
    out["physics_mcores"] = None if physics_cores is None else physics_cores * 1000 / n
    out["overhead"] = (platform - physics_cores) / physics_cores if physics_cores else None
    return out


def _worker_section(doc: dict[str, Any], start: dict[str, Any], end: dict[str, Any]) -> None:
    if not end.get("workers"):
        doc["worker"] = {"note": "worker /metrics not reachable (remote platform)"}
        return
    per: dict[str, Any] = {}
    all_buckets = []
    ticks = overruns = 0.0
    video_bytes = 0.0
    step_cpu: float | None = 0.0
    for name, after in end["workers"].items():
        before = (start.get("workers") or {}).get(name)
        if after is None:
            per[name] = {"note": "no /metrics (worker gone?)"}
            continue
        d = prom.delta(after, before)
        b = bucket_delta(d.buckets.get(TICK, []), None)
        n = b[-1][1] if b else 0.0
        o = d.counter(OVERRUNS)
        per[name] = {
            "ticks": n,
            "overruns": o,
            "p50_ms": histogram_quantile(b, 0.5) * 1e3 if n else None,
            "p99_ms": histogram_quantile(b, 0.99) * 1e3 if n else None,
        }
        all_buckets.append(b)
        ticks += n
        overruns += o
        video_bytes += d.counter(VIDEO_BYTES)
        if step_cpu is not None and STEP_CPU in d.counters:  # a worker older than the counter: unknown
            step_cpu += d.counter(STEP_CPU)
        else:
            step_cpu = None
    merged = merge_buckets(all_buckets)
    sums = sum(
        prom.delta(a, (start.get("workers") or {}).get(k)).sums.get(TICK, 0.0)
        for k, a in end["workers"].items()
        if a is not None
    )
    doc["worker"] = {
        "ticks": ticks,
        "overruns": overruns,
        "overrun_fraction": overruns / ticks if ticks else None,
        "tick_p50_ms": histogram_quantile(merged, 0.5) * 1e3 if ticks else None,
        "tick_p99_ms": histogram_quantile(merged, 0.99) * 1e3 if ticks else None,
        "tick_mean_ms": sums / ticks * 1e3 if ticks else None,
        "tick_buckets": merged,
        "video_bytes": video_bytes,
        "step_cpu_s": step_cpu,
        "per_worker": per,
        "resolution_note": "tick quantiles are interpolated inside the worker histogram's buckets",
    }

"""Synthetic operators: asyncio WebSocket clients, many per process, several processes per run.

The shell around `trajectory` (what to send) and `meter` (what was measured). One process runs
its share of clients on one event loop, reports progress once a second and its own CPU use at the
end, so the parent can tell when the load generator, not the platform, is the bottleneck.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import random
import resource
import statistics
import time
from dataclasses import dataclass
from typing import Any

import msgspec
from websockets.asyncio.client import ClientConnection, connect

from loadtest import trajectory
from loadtest.meter import Meter
from protocol.keys import PoolKeys
from protocol.messages import ClientMessage, Cmd, End, Gripper, Hello, Join, Latency, Leave, Pose, Reset
from protocol.streams import FrameEntry

_enc = msgspec.json.Encoder()
_dec = msgspec.json.Decoder()


def now_ms() -> float:
    return time.time() * 1000.0


@dataclass(frozen=True)
class ClientConfig:
    url: str
    task: str = "lift"
    region: str = "local"
    rate_hz: float = 20.0
    mode: str = "mixed"
    churn: float = 0.0  # chance, after each episode, to leave and rejoin
    video: bool = False
    redis_url: str = ""  # frames are read from Redis directly (video latency), when set
    deadline: float = 0.0  # epoch seconds: every client has left by then
    ramp_s: float = 2.0  # joins spread uniformly over this long
    seed: int = 0
    device: str = "script"
    reach: str = "object"  # object: each episode aims at the task's first object; random: a random point


class SyntheticClient:
    """One operator on one WebSocket: hello, join (maybe queue), episodes, churn, leave."""

    def __init__(self, index: int, cfg: ClientConfig, meter: Meter) -> None:
        self.index, self.cfg, self.meter = index, cfg, meter
        self.rng = random.Random(cfg.seed * 1_000_003 + index)
        self.mode = trajectory.mode_of(index, cfg.mode)
        self.seq = 0
        self.session = ""
        self.assigned = asyncio.Event()
        self.left = asyncio.Event()
        self.welcome = asyncio.Event()
        self.ever_assigned = False
        self.served = False  # got at least one state
        self.queued_at: float | None = None
        self.joined_at = 0.0
        self.max_speed = 0.5
        self.ws: ClientConnection | None = None
        self.state: dict[str, Any] = {}  # the newest state received
        self.fresh_state = asyncio.Event()
        self.ended_episode: int | None = None  # the episode number of the state when the last one ended
        self._reported_at = time.time()
        self._reported_n = 0

    @property
    def stopping(self) -> bool:
        return time.time() >= self.cfg.deadline

    async def send(self, msg: ClientMessage) -> None:
        """Encode a protocol/ message (the same structs the gateway validates against) and send it."""
        assert self.ws is not None
        data = _enc.encode(msg)
        kind = type(msg).__struct_config__.tag
        self.meter.on_send(str(kind), len(data), getattr(msg, "seq", None), getattr(msg, "t", None))
        await self.ws.send(data.decode())

    async def reader(self) -> None:
        assert self.ws is not None
        async for raw in self.ws:
            t = now_ms()
            msg = _dec.decode(raw)
            self.meter.on_message(msg, len(raw), t)
            kind = msg.get("type")
            if kind == "state":
                self.served = True
                self.state = msg
                self.fresh_state.set()
            elif kind == "welcome":
                self.session = msg["session"]
                self.welcome.set()
            elif kind == "queued":
                if self.queued_at is None:
                    self.queued_at = t
            elif kind == "assigned":
                info = msg.get("task_info") or {}
                self.max_speed = float(info.get("max_linear_speed", self.max_speed))
                self.meter.on_assigned(self.joined_at, self.queued_at, t)
                self.state, self.ended_episode = {}, None  # a new slot numbers its own episodes
                self.ever_assigned = True
                self.assigned.set()
            elif kind == "released":
                self.assigned.clear()
                self.queued_at = t
                self.joined_at = t
            elif kind == "left":
                self.left.set()

    async def _sleep_until(self, t: float) -> None:
        await asyncio.sleep(max(0.0, min(t, self.cfg.deadline) - time.time()))

    async def join(self) -> bool:
        self.assigned.clear()
        self.queued_at = None
        self.joined_at = now_ms()
        await self.send(Join(task=self.cfg.task, region=self.cfg.region, device=self.cfg.device))
        remaining = self.cfg.deadline - time.time()
        if remaining <= 0:
            return False
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self.assigned.wait(), remaining)
        return self.assigned.is_set()

    async def aim(self, wait_s: float = 1.0) -> trajectory.Aim | None:
        """Where this episode's object is, from a state of this episode (not of the one this operator
        just ended: the worker's reset starts the next, object moved), or None: no such state within
        `wait_s`, or a task without objects."""
        deadline = time.time() + wait_s
        while not self.state or self.state.get("episode") == self.ended_episode:
            self.fresh_state.clear()
            remaining = deadline - time.time()
            if remaining <= 0:
                return None
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.fresh_state.wait(), remaining)
        return trajectory.aim(self.state)

    async def episode(self) -> None:
        target = await self.aim() if self.cfg.reach == "object" else None
        ep = trajectory.reach_and_grasp(self.rng, target=target)
        start = time.time()
        closed = False
        while not self.stopping and self.assigned.is_set():
            t = time.time() - start
            if t >= ep.duration:
                break
            _, want_closed = trajectory.pose_at(ep, t)
            if want_closed != closed:
                closed = want_closed
                await self.send(Gripper(closed=closed))
            self.seq += 1
            await self.send(
                trajectory.command(ep, t, self.mode, self.seq, now_ms(), self.rng, max_speed=self.max_speed)
            )
            await self.report_latency()
            await asyncio.sleep(trajectory.next_interval(self.rng, self.cfg.rate_hz))
        if not self.assigned.is_set() or self.stopping:
            return
        if self.mode == "pose":  # release the clutch: the next episode engages afresh
            self.seq += 1
            home = Pose(p=[0.0, 0.0, 0.0], q=[1.0, 0.0, 0.0, 0.0])
            await self.send(Cmd(seq=self.seq, t=now_ms(), mode="pose", pose=home, engaged=False))
        if closed:
            await self.send(Gripper(closed=False))
        self.ended_episode = self.state.get("episode")
        await self.send(Reset() if ep.finish == "reset" else End())
        await asyncio.sleep(self.rng.uniform(0.1, 0.4))  # look at the result, then go again

    async def report_latency(self, period_s: float = 2.0) -> None:
        """Every period, the median command round trip since the last report, as the web client sends it
        (the gateway's cobalt_gateway_latency_seconds{kind="command_rtt"})."""
        now = time.time()
        if now - self._reported_at < period_s:
            return
        fresh = self.meter.e2e_ms[self._reported_n :]
        self._reported_at, self._reported_n = now, len(self.meter.e2e_ms)
        if fresh:
            await self.send(Latency(rtt_ms=min(60000.0, statistics.median(fresh))))

    async def leave(self, timeout: float = 3.0) -> None:
        self.left.clear()
        await self.send(Leave())
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self.left.wait(), timeout)
        self.assigned.clear()
        self.meter.forget_pending()

    async def run(self, start_at: float) -> None:
        await self._sleep_until(start_at)
        if self.stopping:
            return
        try:
            async with connect(self.cfg.url, open_timeout=30, max_queue=None) as ws:
                self.ws = ws
                reader = asyncio.create_task(self.reader())
                await self.send(Hello(client=f"loadtest-{self.index}"))
                await asyncio.wait_for(self.welcome.wait(), 30)
                while not self.stopping:
                    if not await self.join():
                        break
                    while not self.stopping:
                        if not self.assigned.is_set():  # released (worker lost): wait for re-homing
                            with contextlib.suppress(TimeoutError):
                                await asyncio.wait_for(
                                    self.assigned.wait(), max(0.01, self.cfg.deadline - time.time())
                                )
                            continue
                        await self.episode()
                        if self.rng.random() < self.cfg.churn and not self.stopping:
                            break
                    if self.stopping:
                        break
                    await self.leave()
                    await self._sleep_until(time.time() + self.rng.uniform(0.5, 2.0))
                await self.leave()
                reader.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await reader
        except Exception as exc:  # a client failing is a result, not a crash of the run
            self.meter.errors[f"client:{type(exc).__name__}"] += 1


async def _frames(clients: list[SyntheticClient], cfg: ClientConfig) -> None:
    """Read every assigned client's frames stream: frame latency = t_enc − t_sent of its seq."""
    from protocol.bus import connect_async

    pool = PoolKeys(cfg.task, cfg.region)
    r = connect_async(cfg.redis_url)
    last: dict[str, bytes | str] = {}
    by_session: dict[str, SyntheticClient] = {}
    try:
        while time.time() < cfg.deadline:
            live = [c for c in clients if c.assigned.is_set() and c.session]
            if not live:
                await asyncio.sleep(0.05)
                continue
            by_session = {c.session: c for c in live}
            streams = {pool.frames(s): last.get(s, "$") for s in by_session}
            try:
                reply = await r.xread(streams, block=100, count=64)
            except Exception:
                await asyncio.sleep(0.2)
                continue
            for key, entries in reply:
                sid = key.decode().rsplit(":", 1)[1]
                last[sid] = entries[-1][0]
                client = by_session.get(sid)
                if client is None:
                    continue
                for _, fields in entries:
                    frame = FrameEntry.from_fields(fields)
                    if frame is not None:
                        client.meter.on_frame(frame.seq, frame.t_enc)
    finally:
        await r.aclose()


def _cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


async def _run_process(indices: list[int], cfg: ClientConfig, window: Any, progress: Any, proc: int) -> dict:
    meters = [Meter() for _ in indices]
    clients = [SyntheticClient(i, cfg, m) for i, m in zip(indices, meters, strict=True)]
    t0, cpu0 = time.time(), _cpu_s()
    rng = random.Random(cfg.seed + 7919 * proc)
    tasks = [asyncio.create_task(c.run(t0 + rng.uniform(0.0, cfg.ramp_s))) for c in clients]
    if cfg.video and cfg.redis_url:
        tasks.append(asyncio.create_task(_frames(clients, cfg)))
    busiest = 0.0
    last_cpu, last_t = cpu0, t0
    while not all(t.done() for t in tasks[: len(clients)]):
        await asyncio.sleep(1.0)
        w = float(window.value)
        for m in meters:
            m.window_ms = w
        t, cpu = time.time(), _cpu_s()
        load = (cpu - last_cpu) / max(1e-6, t - last_t)
        busiest = max(busiest, load)
        last_cpu, last_t = cpu, t
        recent = [x for m in meters for x in m.c2g_ms[-20:]]
        progress.put(
            {
                "proc": proc,
                "assigned": sum(c.assigned.is_set() for c in clients),
                "queued": sum(c.queued_at is not None and not c.assigned.is_set() for c in clients),
                "sent": sum(sum(m.sent.values()) for m in meters),
                "received": sum(sum(m.received.values()) for m in meters),
                "c2g_p50": statistics.median(recent) if recent else math.nan,
                "cpu": load,
            }
        )
    for t in tasks[len(clients) :]:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    wall, cpu = time.time() - t0, _cpu_s() - cpu0
    return {
        "proc": proc,
        "pid": os.getpid(),
        "clients": [
            {"index": c.index, "mode": c.mode, "assigned": c.ever_assigned, "served": c.served, **m.as_dict()}
            for c, m in zip(clients, meters, strict=True)
        ],
        "cpu_s": cpu,
        "wall_s": wall,
        "cpu_fraction": cpu / wall if wall > 0 else math.nan,
        "cpu_peak_fraction": busiest,
    }


def process_main(
    indices: list[int], cfg: ClientConfig, window: Any, progress: Any, results: Any, proc: int
) -> None:
    """Entry of one client process (multiprocessing target)."""
    try:
        import uvloop

        runner = uvloop.run
    except ImportError:  # pragma: no cover - uvloop is a dependency off Windows
        runner = asyncio.run
    try:
        results.put(runner(_run_process(indices, cfg, window, progress, proc)))
    except BaseException as exc:  # the parent must hear back even from a crashed process
        results.put({"proc": proc, "error": repr(exc), "clients": []})

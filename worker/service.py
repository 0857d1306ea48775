"""The worker's I/O shell: the fixed-rate tick loop between Redis and the vectorized engine.

Each tick makes two Redis round trips: one pipeline reads the control stream and the latest command
of every attached session (MGET), one pipeline publishes every slot's state. Ticks are scheduled by
deadline (next = previous deadline + period), so they do not drift; an overrun is counted and the
schedule restarts from now instead of bursting to catch up. With video on (`worker.video`), each
active slot then renders, encodes and XADDs one frame to its session's frames stream.

Every decision (which slot to reset, what to record, what each state message says, when a draining
worker may exit) is the pure tick core's (`worker.tick`); this module reads Redis, calls the core,
steps the engine and writes what the core returned.
"""

from __future__ import annotations

import logging
import os
import secrets
import signal
import socket
import threading
import time
from typing import Any

import msgspec
import redis

from protocol import profile
from protocol.backoff import Backoff
from protocol.bus import connect
from protocol.keys import CONTROL_MAXLEN, POOLS, STATE_MAXLEN, TASKS, PoolKeys
from protocol.messages import EpisodeEnd, session_command_decoder, state_encoder
from protocol.registry import Registry
from protocol.settings import Settings
from protocol.streams import ControlMessage
from worker import metrics
from worker.backends import render_spec
from worker.engine import VectorEnv, make_engine
from worker.health import HealthState
from worker.probe import choose
from worker.recorder import Recorder
from worker.scores import record_score, swept_recorder
from worker.slots import SlotTable
from worker.tasks import TaskSpec, get_task, timestep_of, with_timestep
from worker.tick import (
    Drain,
    EndEpisode,
    EpisodeEvent,
    Keyframe,
    Plan,
    Read,
    ResetSlot,
    SetView,
    SlotEffect,
    StartEpisode,
    TickCore,
)
from worker.video import VideoPipeline, parse_video

log = logging.getLogger("cobalt.worker")
_encode = msgspec.json.Encoder().encode


def make_worker_id(task: str) -> str:
    host = "".join(c if c.isalnum() or c in "-_." else "-" for c in socket.gethostname())
    return f"{task}-{host}-{os.getpid()}-{secrets.token_hex(2)}"


def task_info(task: TaskSpec) -> dict[str, Any]:
    """What the gateway's catalog tells clients about a task (`TaskSpec.info`)."""
    return task.info()


class WorkerService:
    """Moves data between Redis, the tick core and the engine; every decision is `TickCore`'s.

    Collaborators are passed in (`build` makes the real ones from settings), so tests and
    benchmarks can give it their own Redis client, engine, recorder or video pipeline.
    """

    def __init__(
        self,
        settings: Settings,
        task: TaskSpec,
        pool: PoolKeys,
        client: redis.Redis,
        env: VectorEnv,
        *,
        worker_id: str | None = None,
        recorder: Recorder | None = None,
        video: VideoPipeline | None = None,
        health: HealthState | None = None,
    ) -> None:
        self.settings, self.task, self.pool = settings, task, pool
        self.health = health or HealthState()  # what /livez and /readyz judge (worker.health)
        self.id = worker_id or make_worker_id(task.name)
        self.redis, self.env, self.recorder, self.video = client, env, recorder, video
        self.registry = Registry(client)
        self.n = env.n_slots
        self.dt = task.dt
        self.core = TickCore(task, self.n, self.id, recording=recorder is not None, arms=task.arms)
        self._multi_arm = len(task.arms) > 1
        self.drain = Drain(settings.drain_grace_s)
        if recorder is not None:
            recorder.on_episode = self._episode_done
        self.stop_event = threading.Event()
        self.drain_requested = False  # set by SIGTERM; the tick loop (not the handler) tells Redis
        self._control_id: bytes | str = "0-0"
        self._last_heartbeat = 0.0
        self._labels = (pool.task, pool.region)
        self._tick_seconds = metrics.TICK_SECONDS.labels(*self._labels)  # looked up once, not per tick
        self._slots_used = metrics.SLOTS_USED.labels(*self._labels)
        self._step_cpu = metrics.STEP_CPU_SECONDS.labels(*self._labels)
        self._overruns = metrics.OVERRUNS.labels(*self._labels)
        metrics.prepare(self._labels, recorder.journal_dir if recorder is not None else None)
        self._applied_ms = 0.0
        # COBALT_RESET_SEED: reset slot s for the k-th time with seed base + 1000 s + k (tests, benchmarks);
        # unset: every reset draws fresh randomness.
        seed = os.environ.get("COBALT_RESET_SEED", "")
        self._reset_seed = int(seed) if seed else None
        self._resets = [0] * self.n
        self._operators: dict[tuple[str, int], tuple[str, str]] = {}  # open episode -> (user, device)

    @classmethod
    def build(
        cls,
        settings: Settings,
        task: str,
        region: str,
        slots: int = 16,
        threads: int = 2,
        worker_id: str | None = None,
        video: str | None = None,
        health: HealthState | None = None,
    ) -> WorkerService:
        """The real collaborators from settings: Redis client, engine, recorder, video pipeline."""
        spec = get_task(task)
        if settings.physics_timestep:
            spec = with_timestep(spec, settings.physics_timestep)
        pool = PoolKeys(task, region)
        # Timeouts: a worker cut off from Redis must notice (and back off) rather than hang in a read.
        client = connect(settings.redis_url, socket_timeout=2.0, socket_connect_timeout=2.0)
        video_on = parse_video(video, spec.render) is not None
        selection = choose(slots, video_on, spec.build_model())  # logs the choice and why
        metrics.BACKEND.labels(task, region).info(selection.labels())
        env = make_engine(selection.engine.name, spec, slots, threads=threads, device=selection.warp_device)
        render = parse_video(video, render_spec(selection, spec.render))  # None: video off
        pipeline = None
        if render is not None:
            pipeline = VideoPipeline(
                env.model, render, slots, spec.hz, (task, region), threads, codec=selection.codec
            )
        recorder = None
        if settings.record:
            run = settings.run or time.strftime("%Y%m%d", time.gmtime())
            # The engine goes with the demo: Warp (float32) does not replay a MuJoCo demo bit for bit.
            env_kwargs = {"substeps": spec.substeps, "timestep": timestep_of(spec), "engine": env.engine}
            recorder = Recorder(
                settings.data_dir,
                task,
                region,
                run,
                env.model_xml(),
                env_kwargs,
                slots,
                model=env.stored_model(),
                storage_url=settings.storage_url,
                description=spec.description,
                score_fn=spec.score,
                on_swept_attempt=swept_recorder(client, spec.name) if spec.score is not None else None,
            )
        return cls(
            settings, spec, pool, client, env,
            worker_id=worker_id, recorder=recorder, video=pipeline, health=health,
        )

    @property
    def tick(self) -> int:
        return self.core.tick

    @property
    def table(self) -> SlotTable:
        return self.core.table

    # ------------------------------------------------------------ registration
    def register(self) -> None:
        record = {
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "pod": os.environ.get("COBALT_POD_NAME", ""),
            "slots": self.n,
            "started": int(time.time() * 1000),
        }
        self.redis.hset(TASKS, self.pool.task, _encode(task_info(self.task)))
        self.redis.sadd(POOLS, self.pool.name)
        self.registry.register(self.pool, self.id, self.n, self.settings.heartbeat_ttl_ms, record)
        if self.drain.draining:  # re-registered while draining: still no new sessions
            self.redis.sadd(self.pool.draining, self.id)
        self._control_id = "0-0"
        self._carry_out(self.core.detach_all())
        self._last_heartbeat = time.monotonic()
        self.health.registered = True
        log.info("worker %s registered %d slots for %s", self.id, self.n, self.pool.name)

    def _heartbeat(self, now: float) -> None:
        if now - self._last_heartbeat < self.settings.heartbeat_interval_s:
            return
        self._last_heartbeat = now
        registered, draining = self.registry.heartbeat(self.pool, self.id, self.settings.heartbeat_ttl_ms)
        if not registered:  # our lease expired (e.g. a network cut): our sessions live elsewhere now
            self.health.registered = False
            log.warning("worker %s was reaped; re-registering with empty slots", self.id)
            self.register()
        elif draining and self.drain.start(now):
            self.health.draining = True
            log.info(
                "worker %s marked draining: serving its %d session(s) to the end", self.id, self.core.used
            )

    def start_drain(self) -> None:
        """Take no new sessions; `run` exits once the last one leaves or the grace period ends."""
        if self.drain.start(time.monotonic()):
            self.health.draining = True
            log.info("worker %s draining %d session(s)", self.id, self.core.used)
            self.redis.sadd(self.pool.draining, self.id)

    # ------------------------------------------------------------ carrying out the core's effects
    def _carry_out(self, effects: list[SlotEffect]) -> None:
        for effect in effects:
            if isinstance(effect, ResetSlot):
                self.env.reset(effect.slot, seed=self._seed_for(effect.slot))
                if self._multi_arm:
                    pos, quat = self.env.ee_poses_rows([effect.slot])
                else:
                    pos, quat = self.env.ee_pose(effect.slot)
                self.core.reseeded(effect.slot, pos, quat)
            elif isinstance(effect, Keyframe):
                if self.video is not None:
                    self.video.request_keyframe(effect.slot)
            elif isinstance(effect, SetView):
                if self.video is not None:
                    self.video.set_view(effect.slot, effect.session, effect.cameras)
            elif self.recorder is None:
                continue
            elif isinstance(effect, EndEpisode):
                self.recorder.finish(effect.slot, effect.reason, effect.operator_success)
            elif isinstance(effect, EpisodeEvent):
                self.recorder.event(
                    effect.slot, op=effect.op, arm=effect.arm, user=effect.user, device=effect.device
                )
            elif isinstance(effect, StartEpisode):
                if self.task.score is not None:  # whose profile the attempt's score goes to
                    self._operators[(effect.session, effect.episode)] = (effect.user, effect.device)
                self.recorder.start(effect.slot, effect.session, effect.user, effect.device, effect.episode)

    def _seed_for(self, slot: int) -> int | None:
        if self._reset_seed is None:
            return None
        self._resets[slot] += 1
        return self._reset_seed + 1000 * slot + self._resets[slot] - 1

    def _read_inputs(self) -> list[Read]:
        """One pipeline: the control stream (applied at once) and the latest command of each slot
        (of each arm of each slot, for a multi-arm task: one key per arm)."""
        reads = self.core.reads()
        # Multi-arm: one key per arm of each session, (slot, session, arm index, arm key name).
        arm_reads = [
            (slot, session, a, key)
            for slot, session in (reads if self._multi_arm else [])
            for a, key in self.core.command_keys(session)
        ]
        pipe = self.redis.pipeline(transaction=False)
        pipe.xread({self.pool.control(self.id): self._control_id}, count=CONTROL_MAXLEN)
        if arm_reads:
            pipe.execute_command("MGET", *(self.pool.cmd(session, key) for _, session, _, key in arm_reads))
        elif reads:
            # One MGET (a pool's keys share one cluster slot); execute_command: RedisCluster's pipeline
            # refuses mget() by name, since it cannot know the keys share a slot.
            pipe.execute_command("MGET", *(self.pool.cmd(session) for _, session in reads))
        replies = pipe.execute()
        for _, entries in replies[0] or []:
            for entry_id, fields in entries:
                self._control_id = entry_id
                msg = ControlMessage.from_fields(fields)
                if msg is not None:  # a malformed entry is skipped, not fatal
                    self._carry_out(self.core.control(msg))
        if not reads:
            return []
        if arm_reads:
            return [
                (slot, session, session_command_decoder.decode(raw) if raw else None, a)
                for (slot, session, a, _), raw in zip(arm_reads, replies[1], strict=True)
            ]
        return [
            (slot, session, session_command_decoder.decode(raw) if raw else None)
            for (slot, session), raw in zip(reads, replies[1], strict=True)
        ]

    def _episode_done(self, session: str, episode: int, summary: dict[str, Any]) -> None:
        """Tell the operator how the episode scored (runs on the recorder's thread)."""
        message = EpisodeEnd(session=session, episode=episode, **summary)
        user, device = self._operators.pop((session, episode), ("", ""))
        if (
            self.task.score is not None
            and user
            and profile.counts_as_attempt(
                summary["metrics"], summary["reason"], bool(summary.get("kept", True))
            )
        ):
            record_score(self.redis, self.task.name, user, device, summary["metrics"], summary["reason"])
        try:
            self.redis.xadd(
                self.pool.state(session),
                {"m": state_encoder.encode(message)},
                maxlen=STATE_MAXLEN,
                approximate=True,
            )
        except redis.RedisError as exc:
            log.warning("could not publish the episode summary: %s", exc)

    def step_once(self) -> float:
        """Run one tick; returns its duration in seconds."""
        t0 = time.perf_counter()
        read = self._read_inputs()
        plan = self.core.plan(read, time.time() * 1000.0)
        fenced = self._advance(plan) if plan is not None else set()
        if self.video is not None:  # after the state: its latency matters more than a frame's
            held = self.core.video_slots(plan, fenced)
            self.video.publish(self.redis, self.pool, self.core.tick, self.env.data, held, self._applied_ms)
        if self.core.end_tick() and self.recorder is not None:
            self.recorder.sweep()
        self._heartbeat(time.monotonic())
        elapsed = time.perf_counter() - t0
        self._tick_seconds.observe(elapsed)
        self._slots_used.set(len(plan.slots) if plan is not None else 0)
        return elapsed

    def _advance(self, plan: Plan) -> set[str]:
        """Step the engine as planned, journal, then publish every slot's state (fenced)."""
        idx, env = plan.idx, self.env
        if self.recorder is not None:
            states, obs = env.states(idx), env.observation_columns(idx)  # before the step
        cpu0 = time.process_time()  # every thread of the process: the engine steps on a pool
        env.step(plan.pos, plan.quat, plan.gripper, plan.active)
        self._step_cpu.inc(time.process_time() - cpu0)
        self._applied_ms = time.time() * 1000.0
        success, pos, quat, grips = env.stepped(idx)  # read in the stepping threads
        if self._multi_arm:  # every arm, as arm rows
            pos, quat = env.ee_poses_rows(idx)
            grips = env.gripper_openings_rows(idx)
        out = self.core.after_step(
            plan,
            self._applied_ms,
            success,
            pos,
            quat,
            grips,
            stages=env.stages[idx],
            objects=env.object_poses(idx),  # the state's `obs`: what a scripted client sees
        )
        rec = out.records
        if rec is not None and self.recorder is not None:  # before publishing: a state seen is on disk
            self.recorder.record_tick(
                rec.slots,
                actions=rec.actions,
                raw=rec.raw,
                states=states,
                obs=obs,
                success=rec.success,
                times=rec.times,
                target=rec.target,
            )
        fenced = self.registry.publish(self.pool, self.id, out.states, STATE_MAXLEN)
        if fenced:  # the registry gave these slots away (we were cut off): check our lease now
            log.warning(
                "worker %s no longer holds %d session(s); checking its registration", self.id, len(fenced)
            )
            self._last_heartbeat = 0.0
        return set(fenced)

    # ------------------------------------------------------------ the loop
    def _register_when_reachable(self) -> bool:
        """Register, retrying with backoff while Redis is unreachable (a worker that starts before
        Redis, or during an outage, waits unready but live instead of exiting into a crash loop);
        False if told to stop first."""
        backoff = Backoff(base=0.2, cap=5.0)
        while not self.stop_event.is_set():
            self.health.loop_at = time.monotonic()  # alive while it waits
            try:
                self.register()
                return True
            except redis.RedisError as exc:
                delay = backoff.next()
                log.warning("cannot register (%s); retrying in %.1f s", exc, delay)
                self.stop_event.wait(delay)
        return False

    def run(self) -> None:
        if not self._register_when_reachable():
            self.health.stopped = True
            self.shutdown()
            return
        if self.video is not None:
            self.video.open()  # the GL context belongs to this (the tick) thread; fail now if none
        period = self.dt
        deadline = time.monotonic()
        backoff = Backoff(base=0.1, cap=2.0)
        while not self.stop_event.is_set():
            self.health.loop_at = time.monotonic()  # liveness: the loop goes round, Redis or not
            if self.drain.done(time.monotonic(), self.core.used):
                log.info("worker %s drained (%d session(s) left)", self.id, self.core.used)
                break
            try:
                if self.drain_requested:
                    self.start_drain()
                self.step_once()
                self.health.tick_at = time.monotonic()  # readiness: a tick reached Redis and back
                backoff.reset()
            except redis.RedisError as exc:
                delay = backoff.next()
                log.warning("redis error in tick: %s; retrying in %.2f s", exc, delay)
                self.stop_event.wait(delay)
                deadline = time.monotonic()
                continue
            deadline += period
            delay = deadline - time.monotonic()
            if delay > 0:
                self.stop_event.wait(delay)
            else:
                self._overruns.inc()
                deadline = time.monotonic()
        self.health.stopped = True
        self.shutdown()

    def shutdown(self) -> None:
        """Leave the registry so no new session lands here; sessions are re-homed by the gateway."""
        if self.recorder is not None:
            self.recorder.close()
        if self.video is not None:
            self.video.close()
        try:
            self.redis.delete(self.pool.alive(self.id))
            self.registry.reap(self.pool)
        except redis.RedisError:
            pass
        self.env.close()


def install_signal_handlers(service: WorkerService) -> None:
    """SIGTERM drains (sessions finish, within the grace period); SIGINT, or a second SIGTERM, stops."""

    def drain(signum: int, _frame: Any) -> None:
        if service.drain_requested or service.drain.draining:
            stop(signum, _frame)
            return
        log.info("signal %d: draining worker %s", signum, service.id)
        service.drain_requested = True

    def stop(signum: int, _frame: Any) -> None:
        log.info("signal %d: stopping worker %s", signum, service.id)
        service.stop_event.set()

    signal.signal(signal.SIGTERM, drain)
    signal.signal(signal.SIGINT, stop)

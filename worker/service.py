"""The worker's I/O shell: the fixed-rate tick loop between Redis and the vectorized engine.

Each tick makes two Redis round trips: one pipeline reads the control stream and the latest command
of every attached session (MGET), one pipeline publishes every slot's state. Ticks are scheduled by
deadline (next = previous deadline + period), so they do not drift; an overrun is counted and the
schedule restarts from now instead of bursting to catch up. With video on (`worker.video`), each
active slot then renders, encodes and XADDs one frame to its session's frames stream.
"""

from __future__ import annotations

import logging
import os
import secrets
import signal
import socket
import threading
import time
from math import nan
from typing import Any

import msgspec
import numpy as np
import redis

from protocol.backoff import Backoff
from protocol.keys import CONTROL_MAXLEN, POOLS, STATE_MAXLEN, TASKS, PoolKeys
from protocol.messages import SessionCommand, session_command_decoder
from protocol.registry import Registry
from protocol.settings import Settings
from worker import actions, metrics
from worker.control import BatchController
from worker.engine import VectorEnv
from worker.recorder import Recorder, raw_command
from worker.slots import SlotTable
from worker.tasks import TaskSpec, get_task, timestep_of, with_timestep
from worker.video import VideoPipeline, parse_video

log = logging.getLogger("cobalt.worker")
_encode = msgspec.json.Encoder().encode
SWEEP_TICKS = 100  # every ~5 s, finalize journals that a crashed worker left behind


def make_worker_id(task: str) -> str:
    host = "".join(c if c.isalnum() or c in "-_." else "-" for c in socket.gethostname())
    return f"{task}-{host}-{os.getpid()}-{secrets.token_hex(2)}"


def task_info(task: TaskSpec) -> dict[str, Any]:
    """What the gateway's catalog tells clients about a task."""
    return {
        "name": task.name,
        "description": task.description,
        "rate_hz": task.hz,
        "workspace": {"min": list(task.workspace_min), "max": list(task.workspace_max)},
        "max_linear_speed": task.max_lin_speed,
        "max_angular_speed": task.max_ang_speed,
    }


class WorkerService:
    def __init__(
        self,
        settings: Settings,
        task: str,
        region: str,
        slots: int = 16,
        threads: int = 2,
        worker_id: str | None = None,
        video: str | None = None,
    ) -> None:
        self.settings = settings
        self.task = get_task(task)
        if settings.physics_timestep:
            self.task = with_timestep(self.task, settings.physics_timestep)
        self.pool = PoolKeys(task, region)
        self.id = worker_id or make_worker_id(task)
        # Timeouts: a worker cut off from Redis must notice (and back off) rather than hang in a read.
        self.redis = redis.Redis.from_url(settings.redis_url, socket_timeout=2.0, socket_connect_timeout=2.0)
        self.registry = Registry(self.redis)
        self.env = VectorEnv(self.task, slots, threads=threads)
        self.dt = self.task.dt
        self.table = SlotTable(slots)
        self.control = BatchController(self.task, slots, self.dt)
        self.n = slots
        self.tick = 0
        self.stop_event = threading.Event()
        self._control_id: bytes | str = "0-0"
        self._last_heartbeat = 0.0
        self._seqs = [-1] * slots
        self._cmd_times: list[tuple[float, float]] = [(0.0, 0.0)] * slots
        self._labels = (self.pool.task, self.pool.region)
        self._tick_seconds = metrics.TICK_SECONDS.labels(*self._labels)  # looked up once, not per tick
        self._slots_used = metrics.SLOTS_USED.labels(*self._labels)
        self._applied_pos = np.zeros((slots, 3))
        self._applied_quat = np.tile([1.0, 0.0, 0.0, 0.0], (slots, 1))
        self._max_step = self.task.max_lin_speed * self.dt
        self._max_turn = self.task.max_ang_speed * self.dt
        self._applied_ms = 0.0
        render = parse_video(video, self.task.render)  # None: video off
        self.video: VideoPipeline | None = None
        if render is not None:
            self.video = VideoPipeline(self.env.model, render, slots, self.task.hz, self._labels, threads)
        self.recorder: Recorder | None = None
        if settings.record:
            run = settings.run or time.strftime("%Y%m%d", time.gmtime())
            self.recorder = Recorder(
                settings.data_dir,
                task,
                region,
                run,
                self.env.model_xml(),
                {"substeps": self.task.substeps, "timestep": timestep_of(self.task)},
                slots,
                on_episode=self._episode_done,
            )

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
        self._control_id = "0-0"
        for slot in self.table.detach_all():
            if self.recorder is not None:
                self.recorder.finish(slot, "worker_reaped")
            self._reset_slot(slot)
        self._last_heartbeat = time.monotonic()
        log.info("worker %s registered %d slots for %s", self.id, self.n, self.pool.name)

    def _heartbeat(self, now: float) -> None:
        if now - self._last_heartbeat < self.settings.heartbeat_interval_s:
            return
        self._last_heartbeat = now
        registered, _draining = self.registry.heartbeat(self.pool, self.id, self.settings.heartbeat_ttl_ms)
        if not registered:  # our lease expired (e.g. a network cut): our sessions live elsewhere now
            log.warning("worker %s was reaped; re-registering with empty slots", self.id)
            self.register()

    # ------------------------------------------------------------ one tick
    def _reset_slot(self, slot: int) -> None:
        self.env.reset(slot)
        pos, quat = self.env.ee_pose(slot)
        self.control.reset(slot, pos, quat)
        self._applied_pos[slot], self._applied_quat[slot] = pos, quat
        self._seqs[slot] = -1
        self._cmd_times[slot] = (0.0, 0.0)

    def _read_inputs(self) -> dict[int, SessionCommand | None]:
        active = self.table.active
        pipe = self.redis.pipeline(transaction=False)
        pipe.xread({self.pool.control(self.id): self._control_id}, count=CONTROL_MAXLEN)
        if active:
            pipe.mget([self.pool.cmd(self.table.slots[i].session) for i in active])
        replies = pipe.execute()
        for _, entries in replies[0] or []:
            for entry_id, fields in entries:
                self._control_id = entry_id
                self._on_control({k.decode(): v.decode() for k, v in fields.items()})
        commands: dict[int, SessionCommand | None] = {}
        if active:
            for slot, raw in zip(active, replies[1], strict=True):
                if self.table.slots[slot].active:  # still attached after this tick's control messages
                    commands[slot] = session_command_decoder.decode(raw) if raw else None
        for slot in self.table.active:
            commands.setdefault(slot, None)
        return commands

    def _on_control(self, fields: dict[str, str]) -> None:
        slot = int(fields.get("slot", -1))
        if fields.get("op") == "keyframe":  # media service: a viewer attached or lost its reference
            held = 0 <= slot < self.n and self.table.slots[slot].session == fields.get("session")
            if self.video is not None and held:
                self.video.request_keyframe(slot)
            return
        why = self.table.apply(fields.get("op", ""), slot, fields.get("session", ""), fields)
        if why is None:
            return
        if self.recorder is not None:
            reason = {"attach": "preempted", "detach": "leave"}.get(why, why)
            self.recorder.finish(slot, reason, fields.get("operator_success", ""))
        self._reset_slot(slot)
        if self.video is not None:  # attach, reset, end: the picture jumps, start a new GOP
            self.video.request_keyframe(slot)
        state = self.table.slots[slot]
        if self.recorder is not None and state.active:
            self.recorder.start(slot, state.session, state.user, state.device, state.episode)

    def _episode_done(self, session: str, episode: int, summary: dict[str, Any]) -> None:
        """Tell the operator how the episode scored (runs on the recorder's thread)."""
        message = {"type": "episode_end", "session": session, "episode": episode, **summary}
        try:
            self.redis.xadd(
                self.pool.state(session), {"m": _encode(message)}, maxlen=STATE_MAXLEN, approximate=True
            )
        except redis.RedisError as exc:
            log.warning("could not publish the episode summary: %s", exc)

    def step_once(self) -> float:
        """Run one tick; returns its duration in seconds."""
        t0 = time.perf_counter()
        commands = self._read_inputs()
        now_ms = time.time() * 1000.0
        slots = sorted(commands)
        fenced = self._advance(slots, commands, now_ms) if slots else set()
        if self.video is not None:  # after the state: its latency matters more than a frame's
            held = [
                (s, self.table.slots[s].session, self._seqs[s])
                for s in slots
                if self.table.slots[s].session not in fenced
            ]
            self.video.publish(self.redis, self.pool, self.tick, self.env.data, held, self._applied_ms)
        self.tick += 1
        if self.recorder is not None and self.tick % SWEEP_TICKS == 0:
            self.recorder.sweep()
        self._heartbeat(time.monotonic())
        elapsed = time.perf_counter() - t0
        self._tick_seconds.observe(elapsed)
        self._slots_used.set(len(slots))
        return elapsed

    def _advance(
        self, slots: list[int], commands: dict[int, SessionCommand | None], now_ms: float
    ) -> set[str]:
        """Control, record, step and publish every attached slot at once (batched numpy paths)."""
        idx = np.array(slots, dtype=int)
        active = np.zeros(self.n, dtype=bool)
        active[idx] = True
        cmds: list[SessionCommand | None] = [None] * self.n
        for slot, cmd in commands.items():
            cmds[slot] = cmd
            if cmd is not None:
                self._seqs[slot] = cmd.seq
                self._cmd_times[slot] = (cmd.t_sent, cmd.t_recv)
        tpos, tquat, tgrip = self.control.update(cmds, active, now_ms)
        # Apply exactly what is recorded: decode(encode(target)) from the last applied target.
        prev_p, prev_q = self._applied_pos[idx], self._applied_quat[idx]
        acts = actions.encode_batch(
            prev_p, prev_q, tpos[idx], tquat[idx], tgrip[idx], self._max_step, self._max_turn
        )
        p, q, g = actions.decode_batch(prev_p, prev_q, acts, self._max_step, self._max_turn)
        self._applied_pos[idx], self._applied_quat[idx] = p, q
        grip = np.zeros(self.n)
        grip[idx] = g
        if self.recorder is not None:
            states, obs = self.env.states(idx), self.env.observations(idx)  # before the step
        self.env.step(self._applied_pos, self._applied_quat, grip, active)
        self._applied_ms = time.time() * 1000.0
        success = self.env.successes(idx)
        if self.recorder is not None:  # before publishing: a state the client saw is on disk
            for j, slot in enumerate(slots):
                t_sent, t_recv = self._cmd_times[slot] if self._seqs[slot] >= 0 else (nan, nan)
                self.recorder.record(
                    slot,
                    action=acts[j],
                    raw=raw_command(commands[slot]),
                    state=states[j],
                    obs=obs[j],
                    success=bool(success[j]),
                    times=(t_sent / 1000.0, t_recv / 1000.0, self._applied_ms / 1000.0),
                )
        return self._publish(slots, idx, success)

    def _publish(self, slots: list[int], idx: np.ndarray, success: np.ndarray) -> set[str]:
        pos, quat = self.env.ee_poses(idx)
        ps, qs = np.round(pos, 5).tolist(), np.round(quat, 5).tolist()
        grips = np.round(self.env.gripper_openings(idx), 4).tolist()
        cutoff, clamped = self.control.cutoff[idx].tolist(), self.control.clamped[idx].tolist()
        entries = []
        for j, slot in enumerate(slots):
            state = self.table.slots[slot]
            state.step += 1
            t_sent, t_recv = self._cmd_times[slot]
            entries.append(
                (
                    state.session,
                    slot,
                    _encode(
                        {
                            "type": "state",
                            "session": state.session,
                            "worker": self.id,
                            "tick": self.tick,
                            "seq": self._seqs[slot],
                            "t_sent": t_sent,
                            "t_recv": t_recv,
                            "t_applied": self._applied_ms,
                            "ee": {"p": ps[j], "q": qs[j]},
                            "gripper": grips[j],
                            "success": bool(success[j]),
                            "cutoff": cutoff[j],
                            "clamped": clamped[j],
                            "episode": state.episode,
                            "step": state.step,
                        }
                    ),
                )
            )
        fenced = self.registry.publish(self.pool, self.id, entries, STATE_MAXLEN)
        if fenced:  # the registry gave these slots away (we were cut off): check our lease now
            log.warning(
                "worker %s no longer holds %d session(s); checking its registration", self.id, len(fenced)
            )
            self._last_heartbeat = 0.0
        return set(fenced)

    # ------------------------------------------------------------ the loop
    def run(self) -> None:
        self.register()
        if self.video is not None:
            self.video.open()  # the GL context belongs to this (the tick) thread; fail now if none
        period = self.dt
        deadline = time.monotonic()
        backoff = Backoff(base=0.1, cap=2.0)
        while not self.stop_event.is_set():
            try:
                self.step_once()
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
                metrics.OVERRUNS.labels(*self._labels).inc()
                deadline = time.monotonic()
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


def install_signal_handlers(service: WorkerService) -> None:
    def stop(signum: int, _frame: Any) -> None:
        log.info("signal %d: stopping worker %s", signum, service.id)
        service.stop_event.set()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)

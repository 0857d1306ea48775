"""The robot worker's I/O shell: one slot, one arm, one fixed-rate control cycle.

A robot station is a pool of one slot (`task` = the station's name): it registers in the same
registry as the simulation workers, so the gateway assigns, queues and re-homes its operator the same
way, and it publishes the same state messages (plus the robot's fields) through the same fenced Lua
publish. Each cycle: read the control stream and the session's latest command (one pipeline), read
the arm, run `RobotCore.step`, carry its effects out in order, publish a camera frame. The shell
decides nothing; a Redis error only tells the core that the link is down (it holds the arm), and the
short Redis timeouts keep the cycle going so the arm is read and the journal written meanwhile.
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

from protocol.bus import connect
from protocol.keys import CONTROL_MAXLEN, POOLS, STATE_MAXLEN, TASKS, PoolKeys
from protocol.messages import SessionCommand, session_command_decoder
from protocol.registry import Registry
from protocol.settings import Settings
from worker import metrics
from worker.recorder import Recorder
from worker.robot import metrics as robot_metrics
from worker.robot.camera import CameraStream, FrameSource
from worker.robot.core import (
    Effect,
    Faulted,
    FinishEpisode,
    Keyframe,
    MoveTo,
    Publish,
    RecordStep,
    Recover,
    RobotCore,
    SetGripper,
    StartEpisode,
    Stop,
    SweepJournals,
    TickInput,
)
from worker.robot.driver import Driver, RobotReading
from worker.robot.limits import RobotLimits

log = logging.getLogger("cobalt.robot")
_encode = msgspec.json.Encoder().encode
REDIS_TIMEOUT_S = 0.25  # a cut-off Redis costs a cycle or two, never a hung control loop


def make_station_id(station: str) -> str:
    """Like a simulation worker's id (worker.service), without importing the MuJoCo engine."""
    host = "".join(c if c.isalnum() or c in "-_." else "-" for c in socket.gethostname())
    return f"{station}-{host}-{os.getpid()}-{secrets.token_hex(2)}"


def station_info(station: str, limits: RobotLimits, driver: str) -> dict[str, Any]:
    """The catalog entry: the same fields as a simulation task's, plus what makes it a robot."""
    return {
        "name": station,
        "description": f"a real {driver} arm: stricter safety, stop with estop (docs/robot.md)",
        "rate_hz": limits.hz,
        "workspace": {"min": list(limits.workspace_min), "max": list(limits.workspace_max)},
        "max_linear_speed": limits.max_lin_speed,
        "max_angular_speed": limits.max_ang_speed,
        "robot": driver,
    }


class RobotWorker:
    def __init__(
        self,
        settings: Settings,
        station: str,
        region: str,
        driver: Driver,
        limits: RobotLimits | None = None,
        camera: FrameSource | None = None,
        worker_id: str | None = None,
    ) -> None:
        self.settings = settings
        self.limits = limits or RobotLimits()
        self.pool = PoolKeys(station, region)
        self.id = worker_id or make_station_id(station)
        self.driver = driver
        # protocol.bus: $COBALT_REDIS_PASSWORD and Redis Cluster URLs, as every other service
        self.redis = connect(
            settings.redis_url, socket_timeout=REDIS_TIMEOUT_S, socket_connect_timeout=REDIS_TIMEOUT_S
        )
        self.registry = Registry(self.redis)
        self.core = RobotCore(self.limits, self.id)
        self.camera = CameraStream(camera, self.limits.hz) if camera is not None else None
        self.stop_event = threading.Event()
        self._control_id: bytes | str = "0-0"
        self._registered = False
        self._last_heartbeat = 0.0
        self._labels = (self.pool.task, self.pool.region)
        self._tick_seconds = metrics.TICK_SECONDS.labels(*self._labels)
        self._slots_used = metrics.SLOTS_USED.labels(*self._labels)
        self._held = robot_metrics.HELD.labels(*self._labels)
        self._apply_seconds = robot_metrics.APPLY_SECONDS.labels(*self._labels)
        self.reading: RobotReading | None = None
        self.recorder: Recorder | None = None
        if settings.record:
            run = settings.run or time.strftime("%Y%m%d", time.gmtime())
            env_kwargs = {"robot": driver.name, "limits": _limits_dict(self.limits)}
            # The same sink as a simulation worker's: one object per episode at settings.storage_url
            # (COBALT_STORAGE_URL) when set, else the local robomimic file in data_dir.
            self.recorder = Recorder(
                settings.data_dir,
                station,
                region,
                run,
                "",
                env_kwargs,
                1,
                on_episode=self._episode_done,
                storage_url=settings.storage_url,
            )

    # ------------------------------------------------------------ registration
    def register(self) -> None:
        record = {
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "pod": os.environ.get("COBALT_POD_NAME", ""),
            "slots": 1,
            "started": int(time.time() * 1000),
            "robot": self.driver.name,
        }
        info = station_info(self.pool.task, self.limits, self.driver.name)
        self.redis.hset(TASKS, self.pool.task, _encode(info))
        self.redis.sadd(POOLS, self.pool.name)
        self.registry.register(self.pool, self.id, 1, self.settings.heartbeat_ttl_ms, record)
        self._control_id = "0-0"
        if self.reading is not None:
            self._apply(self.core.detach_all(self.reading))
        self._registered = True
        self._last_heartbeat = time.monotonic()
        log.info("robot worker %s registered station %s", self.id, self.pool.name)

    def _heartbeat(self, now: float) -> None:
        if now - self._last_heartbeat < self.settings.heartbeat_interval_s:
            return
        self._last_heartbeat = now
        registered, _draining = self.registry.heartbeat(self.pool, self.id, self.settings.heartbeat_ttl_ms)
        if not registered:
            log.warning("robot worker %s was reaped; re-registering with its slot free", self.id)
            self.register()

    # ------------------------------------------------------------ one cycle
    def _read_inputs(self) -> tuple[list[dict[str, str]], SessionCommand | None, bool]:
        session = self.core.session
        try:
            if not self._registered:
                self.register()
            pipe = self.redis.pipeline(transaction=False)
            pipe.xread({self.pool.control(self.id): self._control_id}, count=CONTROL_MAXLEN)
            if session:
                pipe.get(self.pool.cmd(session))
            replies = pipe.execute()
        except redis.RedisError as exc:
            if self._registered:
                log.warning("redis lost (%s): holding the arm", exc)
            self._registered = False
            return [], None, False
        control: list[dict[str, str]] = []
        for _, entries in replies[0] or []:
            for entry_id, fields in entries:
                self._control_id = entry_id
                control.append({k.decode(): v.decode() for k, v in fields.items()})
        raw = replies[1] if session else None
        command = session_command_decoder.decode(raw) if raw else None
        return control, command, True

    def step_once(self) -> float:
        t0 = time.perf_counter()
        control, command, link_ok = self._read_inputs()
        self.reading = self.driver.read()
        now_ms = time.time() * 1000.0
        video_ms = self.camera.source.last_ms if self.camera is not None else None
        if self.camera is not None and video_ms is None:
            video_ms = 0.0  # no picture yet: as stale as it gets
        effects = self.core.step(TickInput(now_ms, self.reading, control, command, link_ok, video_ms))
        self._apply(effects)
        attached = bool(self.core.session)
        if attached and self.core.hold is not None:
            self._held.inc()
        if link_ok:
            try:
                if attached and self.camera is not None:
                    self.camera.publish(
                        self.redis, self.pool, self.core.session, self.core.tick, self.core.seq, now_ms
                    )
                elif self.camera is not None:
                    self.camera.drop()
                self._heartbeat(time.monotonic())
            except redis.RedisError as exc:
                log.warning("redis lost while publishing (%s): holding the arm", exc)
                self._registered = False
        elapsed = time.perf_counter() - t0
        self._tick_seconds.observe(elapsed)
        self._slots_used.set(int(attached))
        return elapsed

    def _apply(self, effects: list[Effect]) -> None:
        """Carry the core's effects out, in its order (a stop always comes first)."""
        for effect in effects:
            if isinstance(effect, Stop):
                self.driver.stop()
                if effect.reason == "estop":
                    robot_metrics.ESTOPS.labels(*self._labels).inc()
                    log.warning("estop: the arm is stopped until the operator sends reset")
                else:
                    log.info("hold (%s): the arm stops where it is", effect.reason)
            elif isinstance(effect, Recover):
                ok = self.driver.recover(reconnect=effect.reconnect)
                how = "on a new connection " if effect.reconnect else ""
                log.info("operator reset: error recovery %s%s", how, "succeeded" if ok else "failed")
            elif isinstance(effect, MoveTo):
                self.driver.move_to(effect.pos, effect.quat)
                t_recv = self.core.t_recv
                if t_recv == t_recv and self.core.hold is None:
                    self._apply_seconds.observe(max(0.0, time.time() - t_recv / 1000.0))
            elif isinstance(effect, SetGripper):
                self.driver.set_gripper(effect.closed)
            elif isinstance(effect, Faulted):
                robot_metrics.FAULTS.labels(*self._labels).inc()
                log.warning("driver fault: %s (the operator's reset recovers)", effect.description)
            elif isinstance(effect, StartEpisode):
                if self.recorder is not None:
                    self.recorder.start(0, effect.session, effect.user, effect.device, effect.episode)
            elif isinstance(effect, FinishEpisode):
                if self.recorder is not None:
                    self.recorder.finish(0, effect.reason, effect.operator_success)
            elif isinstance(effect, RecordStep):
                if self.recorder is not None:
                    self.recorder.record(
                        0,
                        action=effect.action,
                        raw=effect.raw,
                        state=effect.state,
                        obs=effect.obs,
                        success=False,
                        times=effect.times,
                        moved=effect.moved,
                    )
            elif isinstance(effect, Publish):
                self._publish(effect)
            elif isinstance(effect, Keyframe) and self.camera is not None:
                self.camera.request_keyframe()
            elif isinstance(effect, SweepJournals) and self.recorder is not None:
                self.recorder.sweep()  # on the recorder's thread: retries uploads that failed

    def _publish(self, effect: Publish) -> None:
        try:
            fenced = self.registry.publish(
                self.pool, self.id, [(effect.session, 0, _encode(effect.message))], STATE_MAXLEN
            )
        except redis.RedisError as exc:
            log.warning("redis lost while publishing state (%s)", exc)
            self._registered = False
            return
        if fenced:
            log.warning("robot worker %s no longer holds its session; checking its registration", self.id)
            self._last_heartbeat = 0.0

    def _episode_done(self, session: str, episode: int, summary: dict[str, Any]) -> None:
        message = {"type": "episode_end", "session": session, "episode": episode, **summary}
        try:
            self.redis.xadd(
                self.pool.state(session), {"m": _encode(message)}, maxlen=STATE_MAXLEN, approximate=True
            )
        except redis.RedisError as exc:
            log.warning("could not publish the episode summary: %s", exc)

    # ------------------------------------------------------------ the loop
    def run(self) -> None:
        self.driver.connect()
        try:
            self.register()
        except redis.RedisError as exc:  # the arm is held until Redis answers; the loop retries
            log.warning("redis unavailable at start (%s); retrying every cycle", exc)
        period = self.limits.dt
        deadline = time.monotonic()
        try:
            while not self.stop_event.is_set():
                self.step_once()
                deadline += period
                delay = deadline - time.monotonic()
                if delay > 0:
                    self.stop_event.wait(delay)
                else:
                    metrics.OVERRUNS.labels(*self._labels).inc()
                    deadline = time.monotonic()
        finally:
            self.shutdown()

    def shutdown(self) -> None:
        """Stop the arm first, then leave the registry and close the journal."""
        try:
            self.driver.stop()
        except Exception as exc:
            log.warning("stopping the arm at shutdown: %s", exc)
        if self.recorder is not None:
            self.recorder.close()
        if self.camera is not None:
            self.camera.close()
        try:
            self.redis.delete(self.pool.alive(self.id))
            self.registry.reap(self.pool)
        except redis.RedisError:
            pass
        self.driver.close()


def _limits_dict(limits: RobotLimits) -> dict[str, Any]:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(limits).items()}


def install_signal_handlers(worker: RobotWorker) -> None:
    def stop(signum: int, _frame: Any) -> None:
        log.info("signal %d: stopping robot worker %s", signum, worker.id)
        worker.stop_event.set()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)

"""The scaling policy driving local worker processes (`cobalt up`): the same rules as on Kubernetes.

Start with `min_workers` processes, spawn one more as soon as the free-slot buffer runs out, and
stop idle ones only after the scale-down delay: drain the worker in Redis first, atomically and
only if it is still idle (`Registry.drain_if_idle`; the gateway stops assigning to it), then
SIGTERM the process whose worker record carries its pid (an idle worker drains at once). A
process is never stopped while its worker holds a session.

Call `tick(now)` (sync Redis client) every second or so; `now` is any monotonic clock in seconds.
`stop_all()` on shutdown. Each step publishes the operator's metrics (cobalt_operator_*), as the
Kubernetes timer does.
"""

from __future__ import annotations

import contextlib
import subprocess
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from cobalt_operator import metrics
from cobalt_operator.policy import Decision, PoolSpec, ScalingPolicy
from protocol.keys import PoolKeys
from protocol.registry import Registry


@dataclass(frozen=True)
class Plan:
    """What one tick does to the processes: how many to start, which (by pid) to stop."""

    decision: Decision
    start: int
    stop: tuple[int, ...]


def plan(decision: Decision, running: Sequence[int], pid_of: dict[str, int]) -> Plan:
    """Turn a decision into process actions. Pure: `running` are live pids, `pid_of` worker -> pid."""
    current = len(running)
    if decision.replicas >= current:
        return Plan(decision, decision.replicas - current, ())
    stop = [pid_of[w] for w in decision.drain if pid_of.get(w) in running]
    # The rest of the removal comes from processes with no live worker yet (starting, or broken):
    # they hold no session. Newest first.
    registered = set(pid_of.values())
    spare = [p for p in reversed(running) if p not in registered and p not in stop]
    stop += spare[: max(0, current - decision.replicas - len(stop))]
    return Plan(decision, 0, tuple(stop))


def _pid(value: Any) -> int | None:
    if value is None:
        return None
    try:
        return int(value.decode() if isinstance(value, bytes) else value)
    except ValueError:
        return None


class LocalWorkerPool:
    def __init__(
        self,
        pool: PoolKeys,
        registry_client: Any,
        spawn: Callable[[], subprocess.Popen[Any]],
        slots_per_worker: int,
        min_workers: int = 1,
        max_workers: int = 4,
        buffer: int = 0,
        scale_down_delay_s: float = 30.0,
        stop_timeout_s: float = 10.0,
    ) -> None:
        self.pool = pool
        self._client = registry_client
        self._registry = Registry(registry_client)
        self._spawn = spawn
        self.policy = ScalingPolicy(PoolSpec(slots_per_worker, min_workers, max_workers, buffer,
                                             scale_down_delay_s))
        self.stop_timeout_s = stop_timeout_s
        self.processes: list[subprocess.Popen[Any]] = []  # running, oldest first
        self._stopping: list[subprocess.Popen[Any]] = []
        self.last: Decision | None = None

    # -- the I/O shell: read demand and worker pids, drain idle workers atomically, act on the plan
    def tick(self, now: float) -> Decision:
        """One reconcile step with a sync redis client."""
        with metrics.count_errors(self.pool.task, self.pool.region):
            return self._tick(now)

    def _tick(self, now: float) -> Decision:
        self._reap()
        status = self._registry.status(self.pool)
        alive = [w.worker for w in status.workers if w.alive]
        pids = [self._client.hget(self.pool.worker(w), "pid") for w in alive]
        pid_of = {w: p for w, raw in zip(alive, pids, strict=True) if (p := _pid(raw)) is not None}
        running = [p.pid for p in self.processes]
        decision = self.policy.decide(now, len(running), status.queued, status.workers)
        # Before any signal: a worker that took a session since `status` refuses, and stays.
        drained = self._registry.drain_if_idle(self.pool, decision.drain)
        decision = decision.after_drain(len(running), drained)
        metrics.publish(self.pool.task, self.pool.region, decision, self.policy.spec, status.free)
        return self._execute(plan(decision, running, pid_of))

    def _execute(self, todo: Plan) -> Decision:
        for pid in todo.stop:
            proc = next(p for p in self.processes if p.pid == pid)
            self.processes.remove(proc)
            with contextlib.suppress(ProcessLookupError):
                proc.terminate()
            self._stopping.append(proc)
        for _ in range(todo.start):
            self.processes.append(self._spawn())
        self.last = todo.decision
        return todo.decision

    def _reap(self) -> None:
        """Forget processes that exited (crashed, or drained and done); the next tick replaces them."""
        self.processes = [p for p in self.processes if p.poll() is None]
        self._stopping = [p for p in self._stopping if p.poll() is None]

    def stop_all(self) -> None:
        """SIGTERM every worker, wait up to stop_timeout_s, then SIGKILL what is left."""
        procs = self.processes + self._stopping
        self.processes, self._stopping = [], []
        for p in procs:
            with contextlib.suppress(ProcessLookupError):
                p.terminate()
        for p in procs:
            try:
                p.wait(self.stop_timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

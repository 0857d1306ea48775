"""The scaling policy: demand in, worker count and drain list out. Pure: no I/O, time passed in.

One policy drives both backends (Kubernetes Deployments in `handlers`, local processes in `local`),
so the rules that protect live sessions are written, and tested, once:

- desired = clamp(ceil((used + queued + buffer) / slots_per_worker), min_workers, max_workers);
- scale up at once (a queued user is waiting now);
- scale down only after the demand has stayed below the current size for `scale_down_delay_s`
  (a brief lull must not churn GPU pods), and only by removing idle workers: a worker with a live
  session is never chosen, so the size never drops below the number of busy workers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

from protocol.registry import WorkerStatus

Reason = Literal["scale-up", "scale-down", "at-max", "at-min", "hold-delay", "hold-busy", "steady"]
REASONS: tuple[Reason, ...] = (
    "scale-up", "scale-down", "at-max", "at-min", "hold-delay", "hold-busy", "steady"
)

# controller.kubernetes.io/pod-deletion-cost: the ReplicaSet removes the lowest cost first.
DRAINING_COST = -1000
IDLE_COST = 0
COST_PER_SESSION = 100
MAX_COST = 2**31 - 1  # the annotation is an int32


def needed_workers(used: int, queued: int, buffer: int, slots_per_worker: int) -> int:
    """Workers that would hold every live and queued session plus the free-slot buffer."""
    if slots_per_worker < 1:
        raise ValueError("slots_per_worker must be >= 1")
    demand = max(0, used) + max(0, queued) + max(0, buffer)
    return math.ceil(demand / slots_per_worker)


def desired_workers(
    used: int, queued: int, buffer: int, slots_per_worker: int, min_workers: int, max_workers: int
) -> int:
    """clamp(ceil((used + queued + buffer) / slots), min_workers, max_workers)."""
    if not 0 <= min_workers <= max_workers:
        raise ValueError(f"need 0 <= min_workers <= max_workers, got {min_workers}, {max_workers}")
    need = needed_workers(used, queued, buffer, slots_per_worker)
    return max(min_workers, min(max_workers, need))


def deletion_cost(used: int, draining: bool) -> int:
    """Pod-deletion-cost for a worker: drained idle pods go first, busy pods last (more sessions, later)."""
    if used > 0:
        return min(MAX_COST, COST_PER_SESSION * used)
    return DRAINING_COST if draining else IDLE_COST


@dataclass(frozen=True)
class PoolSpec:
    """The knobs of one pool (a TeleopPool's spec, or `cobalt up`'s settings)."""

    slots_per_worker: int
    min_workers: int = 0
    max_workers: int = 10
    buffer: int = 0
    scale_down_delay_s: float = 60.0

    def __post_init__(self) -> None:
        if self.slots_per_worker < 1:
            raise ValueError("slots_per_worker must be >= 1")
        if not 0 <= self.min_workers <= self.max_workers:
            raise ValueError("need 0 <= min_workers <= max_workers")
        if self.buffer < 0 or self.scale_down_delay_s < 0:
            raise ValueError("buffer and scale_down_delay_s must be >= 0")


@dataclass(frozen=True)
class Decision:
    """What to do now: run `replicas` workers; mark `drain` draining first (they are idle)."""

    replicas: int
    desired: int
    reason: Reason
    drain: tuple[str, ...] = ()
    busy: int = 0  # workers holding live sessions: the floor under `replicas`

    def changes(self, current: int) -> bool:
        return self.replicas != current or bool(self.drain)

    def after_drain(self, current: int, drained: Sequence[str]) -> Decision:
        """The decision once drain-if-idle has run: a worker that took a session after demand was
        read refused to drain and stays, so replicas drop only by the workers that really drained."""
        kept = tuple(w for w in self.drain if w in set(drained))
        refused = len(self.drain) - len(kept)
        if not refused:
            return self
        replicas = min(current, self.replicas + refused)
        reason: Reason = self.reason if replicas != current else "hold-busy"
        return Decision(replicas, self.desired, reason, drain=kept, busy=self.busy + refused)


@dataclass
class ScalingPolicy:
    """The scale-down delay is the only state: when demand first fell below the current size."""

    spec: PoolSpec
    below_since: float | None = field(default=None)

    def decide(
        self, now: float, current: int, queued: int, workers: Sequence[WorkerStatus]
    ) -> Decision:
        """One evaluation. `current` is the size now (Deployment replicas or live processes);
        `workers` are the registry's view (dead ones are ignored)."""
        s = self.spec
        alive = [w for w in workers if w.alive]
        used = sum(w.used for w in alive)
        busy = sum(1 for w in alive if w.used > 0)
        need = needed_workers(used, queued, s.buffer, s.slots_per_worker)
        desired = desired_workers(used, queued, s.buffer, s.slots_per_worker, s.min_workers, s.max_workers)

        if desired > current:
            self.below_since = None
            return Decision(desired, desired, "scale-up", busy=busy)
        if desired == current:
            self.below_since = None
            reason: Reason = "at-max" if need > s.max_workers else (
                "at-min" if need < s.min_workers else "steady")
            return Decision(current, desired, reason, busy=busy)

        # desired < current: wait out the delay, then remove only idle workers.
        if self.below_since is None:
            self.below_since = now
        if now - self.below_since < s.scale_down_delay_s:
            return Decision(current, desired, "hold-delay", busy=busy)
        target = max(desired, busy)
        removable = current - target
        if removable <= 0:  # every worker we have holds sessions
            return Decision(current, desired, "hold-busy", busy=busy)
        # Idle workers still in service, in a stable order (the drained ones are already going).
        idle = sorted((w.worker for w in alive if w.used == 0 and not w.draining), reverse=True)
        in_service = sum(1 for w in alive if not (w.draining and w.used == 0))
        # Replicas without a live worker (pending, crashed, starting) hold no session: they go first.
        vacant = max(0, current - in_service)
        drain = tuple(idle[: max(0, removable - vacant)])
        replicas = current - min(removable, vacant + len(drain))
        if replicas == current:
            return Decision(current, desired, "hold-busy", busy=busy)
        self.below_since = None  # the next step down waits a full delay again
        return Decision(replicas, desired, "scale-down", drain=drain, busy=busy)

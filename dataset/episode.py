"""The in-memory episode the worker hands to the dataset layer.

One `Episode` is one demonstration: per-step arrays (all with the same leading length T) plus the
metadata that becomes HDF5 attributes. Keeping it a plain dataclass of numpy arrays means the journal,
the robomimic writer, the metrics and the tests all speak the same type without importing the worker.

Conventions (docs/metrics.md, robomimic): `states[t]` and `obs[k][t]` are observed *before*
`actions[t]` is applied; `targets[k][t]` is the commanded target that `actions[t]` set (what the
controller tracks during step t); times are seconds on one synchronized clock (Unix epoch); quaternions
under robosuite-named obs keys (`robot0_eef_quat`, `object`) and in `targets` are **xyzw** (robosuite's
order), everything else MuJoCo's wxyz (docs/data.md).
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from dataset import metrics as _metrics
from dataset.model import StoredModel

# Obs keys the default metric function reads (end-effector pose); the worker may pass its own.
DEFAULT_POS_KEY = "eef_pos"
DEFAULT_QUAT_KEY = "eef_quat"
QUAT_ORDERS = ("xyzw", "wxyz")


def xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return q[..., [3, 0, 1, 2]]


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return q[..., [1, 2, 3, 0]]


@dataclass
class Episode:
    """One demonstration as recorded by a worker slot."""

    actions: np.ndarray  # (T, A) float
    states: np.ndarray  # (T, D) float: simulator state before actions[t]
    obs: dict[str, np.ndarray] = field(default_factory=dict)  # key -> (T, ...)
    rewards: np.ndarray | None = None  # (T,); zeros if None
    successes: np.ndarray | None = None  # (T,) bool: task success observed at step t
    client_sent: np.ndarray | None = None  # (T,) s: client send time of the command applied at t
    gateway_received: np.ndarray | None = None  # (T,) s
    worker_applied: np.ndarray | None = None  # (T,) s: tick time at which actions[t] was applied
    raw_actions: np.ndarray | None = None  # (T, K): device commands before the controller
    # commanded target after actions[t]: pos (T,3), quat (T,4) xyzw, gripper (T,1) 0 open .. 1 closed
    targets: dict[str, np.ndarray] = field(default_factory=dict)
    # metadata
    task: str = ""
    operator: str = ""
    device: str = ""
    region: str = ""
    session: str = ""
    episode_id: str = field(default_factory=lambda: uuid.uuid4().hex)
    model_file: str = ""  # MJCF XML of the model the states belong to (informational)
    model_hash: str = ""  # sha256 of the exact compiled model (MJB), stored as models/<hash>
    model: StoredModel | None = None  # that model, when loaded
    start_time: float = float("nan")  # s
    end_time: float = float("nan")  # s
    success: bool = False
    interrupted: bool = False  # recovered from a journal after a crash
    end_reason: str = ""  # "success" | "reset" | "timeout" | "leave" | "crash" | ...
    metrics: dict[str, float] = field(default_factory=dict)
    extra_attrs: dict[str, str | int | float | bool] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.actions = np.asarray(self.actions, dtype=np.float64)
        self.states = np.asarray(self.states, dtype=np.float64)
        if self.actions.ndim == 1:
            self.actions = self.actions[:, None]
        if self.states.ndim == 1:
            self.states = self.states[:, None]
        n = len(self.actions)
        if len(self.states) != n:
            raise ValueError(f"states has {len(self.states)} steps, actions {n}")
        self.obs = {k: np.asarray(v) for k, v in self.obs.items()}
        self.targets = {k: np.asarray(v, dtype=np.float64) for k, v in self.targets.items()}
        for what, arrays in (("obs", self.obs), ("targets", self.targets)):
            for k, v in arrays.items():
                if len(v) != n:
                    raise ValueError(f"{what}[{k!r}] has {len(v)} steps, actions {n}")
        if self.model is not None and not self.model_hash:
            self.model_hash = self.model.sha256
        for name in ("rewards", "successes", "client_sent", "gateway_received", "worker_applied",
                     "raw_actions"):
            v = getattr(self, name)
            if v is not None:
                v = np.asarray(v)
                if len(v) != n:
                    raise ValueError(f"{name} has {len(v)} steps, actions {n}")
                setattr(self, name, v)

    @property
    def num_samples(self) -> int:
        return len(self.actions)

    @property
    def duration(self) -> float:
        """end − start if both are known, else the span of worker_applied (0 if unknown)."""
        if np.isfinite(self.start_time) and np.isfinite(self.end_time):
            return float(self.end_time - self.start_time)
        if self.worker_applied is not None and len(self.worker_applied) > 1:
            return float(self.worker_applied[-1] - self.worker_applied[0])
        return 0.0


MetricsFn = Callable[[Episode], dict[str, float]]


def sim_times(ep: Episode) -> np.ndarray | None:
    """Simulation time of each step: element 0 of a MuJoCo `mjSTATE_FULLPHYSICS` state vector."""
    if ep.states.ndim == 2 and ep.states.shape[1] > 0 and ep.num_samples:
        return ep.states[:, 0].copy()
    return None


def compute_metrics(
    ep: Episode,
    pos_key: str = DEFAULT_POS_KEY,
    quat_key: str = DEFAULT_QUAT_KEY,
    window: int = _metrics.DEFAULT_WINDOW,
    quat_order: str = "wxyz",
    sim_time: bool = False,
) -> dict[str, float]:
    """All per-episode metrics of `ep` (see `metrics.episode_metrics`), reading the pose from obs.

    `quat_order` is the order of `obs[quat_key]`; with `sim_time` the motion metrics (jitter) use the
    simulation clock from `states[:, 0]` instead of the wall-clock tick times."""
    if quat_order not in QUAT_ORDERS:
        raise ValueError(f"quat_order must be one of {QUAT_ORDERS}, not {quat_order!r}")
    t = ep.worker_applied if ep.worker_applied is not None else np.arange(ep.num_samples, dtype=float)
    quats = ep.obs.get(quat_key)
    if quats is not None and quat_order == "xyzw":
        quats = xyzw_to_wxyz(quats)
    return _metrics.episode_metrics(
        t,
        ep.obs.get(pos_key),
        quats,
        motion_t=sim_times(ep) if sim_time else None,
        client_sent=ep.client_sent,
        gateway_received=ep.gateway_received,
        success=ep.successes,
        start_time=ep.start_time if np.isfinite(ep.start_time) else None,
        end_time=ep.end_time if np.isfinite(ep.end_time) else None,
        window=window,
    )


def with_metrics(ep: Episode, fn: MetricsFn | None = compute_metrics) -> Episode:
    """Fill `ep.metrics` in place when empty (a crash-recovered episode has none) and return it."""
    if fn is not None and not ep.metrics:
        ep.metrics = dict(fn(ep))
    return ep


def stack_obs(steps: list[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Per-step obs dicts -> per-key (T, ...) arrays (keys of the first step)."""
    if not steps:
        return {}
    return {k: np.stack([np.asarray(s[k]) for s in steps]) for k in steps[0]}

"""Capacity model: measured per-session costs → the cluster N operators need, and its price. Pure.

Each cost is linear in sessions: fixed (measured with the platform idle, before any client) plus
per session (window minus idle, divided by the sessions served). Everything that is not measured
is an `Assumptions` field, printed with the plan.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any


@dataclass(frozen=True)
class Costs:
    """Measured on one machine: CPU cores, Redis ops and bytes, per second."""

    sessions: int  # served in the calibration run
    workers: int  # worker processes in it
    worker_fixed_cores: float  # per worker process, idle
    worker_cores_per_session: float
    gateway_fixed_cores: float
    gateway_cores_per_client: float
    redis_fixed_cores: float
    redis_cores_per_session: float
    redis_ops_per_session_s: float
    redis_bytes_per_session_s: float  # in + out
    client_bytes_per_session_s: float  # gateway → client (state), the WebSocket egress
    video_bytes_per_session_s: float = 0.0  # H.264 (0: measured without video)
    worker_cores_per_session_video: float | None = None  # from a --video run, when there was one


def _cores(d: dict[str, float], prefix: str) -> float:
    """Cores of the services named `prefix`...; "<service>:<part>" entries are within their service."""
    return sum(v for k, v in d.items() if k.startswith(prefix) and ":" not in k and math.isfinite(v))


def costs_from_run(doc: dict[str, Any], video_doc: dict[str, Any] | None = None) -> Costs:
    """Per-session costs of a run document (runner.aggregate), optionally with its --video twin."""
    win, idle = doc["cost"]["window"], doc["cost"]["idle"]
    n = max(1, doc["clients"]["served"])
    workers = doc["config"]["workers"]

    def split(prefix: str, per: int) -> tuple[float, float]:
        fixed = _cores(idle["cores"], prefix)
        return fixed / (workers if prefix == "worker" else 1), max(
            0.0, _cores(win["cores"], prefix) - fixed
        ) / per

    wf, wp = split("worker", n)
    gf, gp = split("gateway", n)
    rf, rp = split("redis", n)
    rw, ri = win["redis_per_s"], idle["redis_per_s"]
    ops = max(0.0, rw["total_commands_processed"] - ri["total_commands_processed"]) / n
    rbytes = sum(max(0.0, rw[k] - ri[k]) for k in ("total_net_input_bytes", "total_net_output_bytes")) / n
    client_bytes = doc["cost"]["client_bytes_per_s"]["received"] / n
    c = Costs(n, workers, wf, wp, gf, gp, rf, rp, ops, rbytes, client_bytes)
    if video_doc is not None:
        v = costs_from_run(video_doc)
        vb = (
            video_doc["worker"].get("video_bytes", 0.0)
            / max(1e-6, video_doc["window_s"])
            / max(1, video_doc["clients"]["served"])
        )
        c = replace(
            c, worker_cores_per_session_video=v.worker_cores_per_session, video_bytes_per_session_s=vb
        )
    return c


def predict(c: Costs, sessions: int, workers: int) -> dict[str, float]:
    """What a run of `sessions` clients on `workers` worker processes should measure (this machine)."""
    return {
        "worker_cores": workers * c.worker_fixed_cores + sessions * c.worker_cores_per_session,
        "gateway_cores": c.gateway_fixed_cores + sessions * c.gateway_cores_per_client,
        "redis_cores": c.redis_fixed_cores + sessions * c.redis_cores_per_session,
        "redis_ops_s": sessions * c.redis_ops_per_session_s,
        "client_bytes_s": sessions * c.client_bytes_per_session_s,
    }


def measured(doc: dict[str, Any]) -> dict[str, float]:
    """The same quantities as `predict`, from a run document (idle Redis traffic subtracted)."""
    win, idle = doc["cost"]["window"], doc["cost"]["idle"]
    rw, ri = win["redis_per_s"], idle["redis_per_s"]
    return {
        "worker_cores": _cores(win["cores"], "worker"),
        "gateway_cores": _cores(win["cores"], "gateway"),
        "redis_cores": _cores(win["cores"], "redis"),
        "redis_ops_s": max(0.0, rw["total_commands_processed"] - ri["total_commands_processed"]),
        "client_bytes_s": doc["cost"]["client_bytes_per_s"]["received"],
    }


def errors(pred: dict[str, float], meas: dict[str, float]) -> dict[str, float | None]:
    """Relative error (pred − meas) / meas per quantity; None where nothing was measured."""
    return {k: ((pred[k] - meas[k]) / meas[k] if meas.get(k) else None) for k in pred}


@dataclass(frozen=True)
class Assumptions:
    """Everything the plan takes on faith; each one is printed beside the result."""

    gpu: str = "t4"
    node_cores: int = 8
    node_price: float | None = 0.92  # $ per node-hour; None: no cost figures
    utilization: float = 0.7  # plan every core to this load: headroom for bursts and noisy neighbours
    slots_per_worker: int = 64
    video: bool = True  # operators watch video (WebRTC) in production
    egress_price: float = 0.09  # $ per GB to the internet
    demos_per_user_hour: float = 120.0
    redis_cores_per_shard: float = 1.0  # Redis executes commands on one thread
    colocated: bool = True  # gateways and Redis run on the same node type as workers


GPU_PROFILES: dict[str, dict[str, Any]] = {
    # Assumed node shapes, not quotes: change them with --node-cores / --node-price.
    "t4": {"node_cores": 8, "node_price": 0.92},  # price: the issue's --gpu-price example
    "h100": {"node_cores": 32, "node_price": None},  # no price assumed: pass --node-price
}


def plan(c: Costs, a: Assumptions, operators: int, regions: int) -> dict[str, Any]:
    """Nodes, gateways, Redis shards and egress per region; cost per hour and per 1,000 demos."""
    per_region = math.ceil(operators / max(1, regions))
    worker_per_session = c.worker_cores_per_session
    if a.video:
        worker_per_session = c.worker_cores_per_session_video or worker_per_session
    budget = a.node_cores * a.utilization
    per_session_cores = worker_per_session + c.worker_fixed_cores / a.slots_per_worker
    sessions_per_node = max(1, math.floor(budget / per_session_cores)) if per_session_cores > 0 else 10**6
    worker_nodes = math.ceil(per_region / sessions_per_node)
    gw_capacity = (
        math.floor((a.utilization - c.gateway_fixed_cores) / c.gateway_cores_per_client)
        if c.gateway_cores_per_client > 0
        else 10**6
    )
    gateways = math.ceil(per_region / max(1, gw_capacity))
    redis_cores = c.redis_fixed_cores + per_region * c.redis_cores_per_session
    shards = max(1, math.ceil(redis_cores / (a.redis_cores_per_shard * a.utilization)))
    support_nodes = math.ceil((gateways + shards) / a.node_cores) if a.colocated else 0
    egress_bps = per_region * (
        c.client_bytes_per_session_s + (c.video_bytes_per_session_s if a.video else 0.0)
    )
    nodes_total = (worker_nodes + support_nodes) * regions
    out: dict[str, Any] = {
        "operators": operators,
        "regions": regions,
        "operators_per_region": per_region,
        "per_region": {
            "sessions_per_worker_node": sessions_per_node,
            "worker_nodes": worker_nodes,
            "gateways": gateways,
            "clients_per_gateway": gw_capacity,
            "redis_shards": shards,
            "redis_ops_s": per_region * c.redis_ops_per_session_s,
            "redis_bytes_s": per_region * c.redis_bytes_per_session_s,
            "support_nodes": support_nodes,
            "egress_gbps": egress_bps * 8 / 1e9,
        },
        "nodes_total": nodes_total,
        "assumptions": asdict(a),
        "costs": asdict(c),
        "video_cost_measured": c.worker_cores_per_session_video is not None,
    }
    if a.node_price is not None:
        egress_h = egress_bps * regions * 3600 / 1e9 * a.egress_price
        per_hour = nodes_total * a.node_price + egress_h
        demos_h = operators * a.demos_per_user_hour
        out.update(
            cost_per_hour=per_hour,
            egress_cost_per_hour=egress_h,
            cost_per_1000_demos=per_hour / demos_h * 1000 if demos_h else None,
        )
    else:
        out.update(cost_per_hour=None, egress_cost_per_hour=None, cost_per_1000_demos=None)
    return out

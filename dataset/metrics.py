"""Per-episode demonstration quality metrics (pure numpy; definitions in docs/metrics.md).

Every function takes arrays and returns floats, with no clock or I/O inside, so the same code scores
an episode live in the worker, offline from an HDF5 file, and in the unit tests against hand values.
Undefined values (too few samples, no latency data) are NaN, never 0, so that filters and summaries
can tell "perfectly smooth" from "not measured".
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from protocol import quat

DEFAULT_WINDOW = 10  # L: samples per jitter window (docs/metrics.md)
NAN = float("nan")


# --- rotations -------------------------------------------------------------------------------


def quat_wxyz_to_matrix(q: ArrayLike) -> np.ndarray:
    """(…, 4) wxyz quaternions (normalized here; q and −q equal) -> (…, 3, 3) rotation matrices."""
    return quat.to_matrix(np.asarray(q, dtype=np.float64))


def _as_matrices(rot: ArrayLike) -> np.ndarray:
    rot = np.asarray(rot, dtype=np.float64)
    if rot.ndim == 2 and rot.shape[-1] == 4:
        return quat_wxyz_to_matrix(rot)
    if rot.ndim == 3 and rot.shape[-2:] == (3, 3):
        return rot
    raise ValueError(f"expected (T,4) wxyz quaternions or (T,3,3) matrices, got {rot.shape}")


def relative_angles(rot: ArrayLike) -> np.ndarray:
    """θ_t = arccos(clip((tr(R_tᵀR_{t+1}) − 1)/2, −1, 1)) for t = 0..T−2 (radians, in [0, π])."""
    r = _as_matrices(rot)
    if len(r) < 2:
        return np.zeros(0)
    tr = np.einsum("tji,tji->t", r[:-1], r[1:])  # tr(AᵀB) = Σ_ij A_ij B_ij
    out: np.ndarray = np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))
    return out


def _matrix_log(m: np.ndarray) -> np.ndarray:
    """(N,3,3) rotations -> (N,3) rotation vectors (axis·angle), angle from the same arccos formula."""
    tr = np.trace(m, axis1=-2, axis2=-1)
    theta = np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))
    w = 0.5 * np.stack([m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], -1)
    s = np.sin(theta)
    out = np.zeros((len(m), 3))
    small = s < 1e-6
    # regular case: axis = w / sin θ
    reg = ~small
    out[reg] = w[reg] * (theta[reg] / s[reg])[:, None]
    # θ ≈ 0: log ≈ w (first order); θ ≈ π: axis from the diagonal of (R + I)/2 = a aᵀ
    near0 = small & (theta < 1.0)
    out[near0] = w[near0]
    nearpi = small & ~near0
    for i in np.flatnonzero(nearpi):
        b = (m[i] + np.eye(3)) / 2.0
        k = int(np.argmax(np.diag(b)))
        a = b[:, k] / math.sqrt(max(b[k, k], 1e-300))
        out[i] = a / np.linalg.norm(a) * theta[i]
    return out


# --- helpers ---------------------------------------------------------------------------------


def strictly_increasing(t: ArrayLike) -> np.ndarray:
    """Indices of the samples kept for derivatives: each sample whose time is strictly later than every
    earlier kept sample. Duplicate (Δt = 0) or backwards timestamps are dropped (first one wins), so
    velocities never divide by zero (docs/metrics.md, "Duplicate timestamps")."""
    t = np.asarray(t, dtype=np.float64)
    if len(t) == 0:
        return np.zeros(0, dtype=int)
    keep = [0]
    last = t[0]
    for i in range(1, len(t)):
        if t[i] > last:
            keep.append(i)
            last = t[i]
    return np.asarray(keep, dtype=int)


def _accelerations(t: np.ndarray, v: np.ndarray) -> np.ndarray:
    """a_t = (v_{t+1} − v_t) / Δt′_t with Δt′_t = (Δt_t + Δt_{t+1}) / 2; v has one row per Δt."""
    dt = np.diff(t)
    dtp = (dt[:-1] + dt[1:]) / 2.0
    out: np.ndarray = (v[1:] - v[:-1]) / dtp[:, None]
    return out


def windowed_max_mean(acc_mag: np.ndarray, n_samples: int, window: int) -> float:
    """Mean over windows of `window` consecutive samples (stride 1) of the largest acceleration
    magnitude whose three samples lie in the window. a_j uses samples j, j+1, j+2, so window k
    (samples k..k+L−1) holds a_k..a_{k+L−3}. With fewer than L samples there is one window."""
    if window < 3:
        raise ValueError("window must be >= 3 samples")
    if len(acc_mag) == 0:
        return NAN
    if n_samples <= window:
        return float(np.max(acc_mag))
    w = window - 2
    view = np.lib.stride_tricks.sliding_window_view(acc_mag, w)
    return float(np.mean(view.max(axis=1)))


# --- metrics ---------------------------------------------------------------------------------


def completion_time(
    t: ArrayLike, success: ArrayLike | None, start_time: float | None = None, end_time: float | None = None
) -> tuple[float, bool]:
    """(seconds, completed). First success time − start if any step succeeded, else the episode
    duration (end − start). start defaults to t[0], end to t[-1]."""
    t = np.asarray(t, dtype=np.float64)
    if len(t) == 0:
        return NAN, False
    start = float(t[0]) if start_time is None else float(start_time)
    end = float(t[-1]) if end_time is None else float(end_time)
    if success is not None:
        s = np.asarray(success, dtype=bool)
        idx = np.flatnonzero(s)
        if len(idx):
            return float(t[idx[0]] - start), True
    return end - start, False


def _distinct_commands(client_sent: np.ndarray, gateway_received: np.ndarray | None) -> np.ndarray:
    """Indices of steps that carry a new command: a command re-applied on later ticks (no new message
    arrived) repeats its client_sent time and would otherwise be counted once per tick."""
    keep = np.ones(len(client_sent), dtype=bool)
    same = client_sent[1:] == client_sent[:-1]
    if gateway_received is not None:
        same &= gateway_received[1:] == gateway_received[:-1]
    keep[1:] = ~same
    keep &= np.isfinite(client_sent)
    if gateway_received is not None:
        keep &= np.isfinite(gateway_received)
    return np.flatnonzero(keep)


def latency_stats(client_sent: ArrayLike, gateway_received: ArrayLike) -> dict[str, float]:
    """mean/p50/p95 of gateway_received − client_sent over distinct commands (seconds; clocks are
    assumed synchronized). Percentiles: numpy 'linear' interpolation. NaN when no command."""
    cs = np.asarray(client_sent, dtype=np.float64)
    gr = np.asarray(gateway_received, dtype=np.float64)
    idx = _distinct_commands(cs, gr)
    if len(idx) == 0:
        return {"latency_mean_s": NAN, "latency_p50_s": NAN, "latency_p95_s": NAN}
    d = gr[idx] - cs[idx]
    return {
        "latency_mean_s": float(np.mean(d)),
        "latency_p50_s": float(np.percentile(d, 50)),
        "latency_p95_s": float(np.percentile(d, 95)),
    }


def path_length(positions: ArrayLike) -> float:
    """Σ_t ‖p_{t+1} − p_t‖ (metres)."""
    p = np.asarray(positions, dtype=np.float64)
    if len(p) < 2:
        return 0.0
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))


def rotation_length(rot: ArrayLike) -> float:
    """Σ_t arccos(clip((tr(R_tᵀR_{t+1}) − 1)/2, −1, 1)) (radians); wxyz quaternions or matrices."""
    return float(np.sum(relative_angles(rot)))


def translational_jitter(t: ArrayLike, positions: ArrayLike, window: int = DEFAULT_WINDOW) -> float:
    """Mean windowed maximum of ‖a_t‖ (m/s²) with irregular Δt; NaN with < 3 distinct-time samples."""
    times = np.asarray(t, dtype=np.float64)
    p = np.asarray(positions, dtype=np.float64)
    keep = strictly_increasing(times)
    times, p = times[keep], p[keep]
    if len(times) < 3:
        return NAN
    v = np.diff(p, axis=0) / np.diff(times)[:, None]
    a = _accelerations(times, v)
    return windowed_max_mean(np.linalg.norm(a, axis=1), len(times), window)


def rotational_jitter(t: ArrayLike, rot: ArrayLike, window: int = DEFAULT_WINDOW) -> float:
    """As translational, with ω_t = Log(R_{t+1} R_tᵀ) / Δt_t (world-frame angular velocity, rad/s)
    and α_t = (ω_{t+1} − ω_t) / Δt′_t (rad/s²)."""
    times = np.asarray(t, dtype=np.float64)
    r = _as_matrices(rot)
    keep = strictly_increasing(times)
    times, r = times[keep], r[keep]
    if len(times) < 3:
        return NAN
    rel = np.einsum("tij,tkj->tik", r[1:], r[:-1])  # R_{t+1} R_tᵀ
    w = _matrix_log(rel) / np.diff(times)[:, None]
    a = _accelerations(times, w)
    return windowed_max_mean(np.linalg.norm(a, axis=1), len(times), window)


def loop_jitter(times: ArrayLike, dedupe: bool = False) -> float:
    """Population std (ddof=0) of successive intervals (seconds); NaN with < 2 intervals. With
    `dedupe`, consecutive equal times (one command applied on several ticks) count once."""
    x = np.asarray(times, dtype=np.float64)
    x = x[np.isfinite(x)]
    if dedupe and len(x):
        x = x[np.concatenate([[True], x[1:] != x[:-1]])]
    if len(x) < 3:
        return NAN
    return float(np.std(np.diff(x)))


def reset_rate(num_resets: int, num_episodes: int) -> float:
    """resets / episodes over a set of episodes; NaN for no episodes."""
    return NAN if num_episodes <= 0 else num_resets / num_episodes


def episode_metrics(
    t: ArrayLike,
    positions: ArrayLike | None = None,
    quats_wxyz: ArrayLike | None = None,
    *,
    client_sent: ArrayLike | None = None,
    gateway_received: ArrayLike | None = None,
    success: ArrayLike | None = None,
    start_time: float | None = None,
    end_time: float | None = None,
    window: int = DEFAULT_WINDOW,
    motion_t: ArrayLike | None = None,
) -> dict[str, float]:
    """All per-episode metrics as a flat dict of floats (NaN = undefined); keys in docs/metrics.md.

    `t` is the worker's per-step tick time (seconds, the server loop); `client_sent` and
    `gateway_received` the per-step command times (seconds, one synchronized clock). `motion_t` is
    the time base of the motion derivatives (jitter): the simulation time of each step, which advances
    exactly one control period per step while wall-clock ticks wander; default `t`.
    """
    t = np.asarray(t, dtype=np.float64)
    mt = t if motion_t is None else np.asarray(motion_t, dtype=np.float64)
    if len(mt) != len(t):
        raise ValueError(f"motion_t has {len(mt)} samples, t {len(t)}")
    ct, done = completion_time(t, success, start_time, end_time)
    out: dict[str, float] = {
        "num_samples": float(len(t)),
        "duration_s": (
            (float(end_time) if end_time is not None else (float(t[-1]) if len(t) else NAN))
            - (float(start_time) if start_time is not None else (float(t[0]) if len(t) else NAN))
        ),
        "completion_time_s": ct,
        "completed": 1.0 if done else 0.0,
        "path_length_m": NAN,
        "rotation_length_rad": NAN,
        "jitter_trans_mps2": NAN,
        "jitter_rot_radps2": NAN,
        "server_loop_jitter_s": loop_jitter(t),
        "client_loop_jitter_s": NAN,
    }
    if positions is not None:
        out["path_length_m"] = path_length(positions)
        out["jitter_trans_mps2"] = translational_jitter(mt, positions, window)
    if quats_wxyz is not None:
        out["rotation_length_rad"] = rotation_length(quats_wxyz)
        out["jitter_rot_radps2"] = rotational_jitter(mt, quats_wxyz, window)
    if client_sent is not None and gateway_received is not None:
        out.update(latency_stats(client_sent, gateway_received))
    else:
        out.update({"latency_mean_s": NAN, "latency_p50_s": NAN, "latency_p95_s": NAN})
    if client_sent is not None:
        out["client_loop_jitter_s"] = loop_jitter(client_sent, dedupe=True)
    return out

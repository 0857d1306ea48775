"""Metrics against hand-computed values on tiny trajectories (docs/metrics.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dataset import metrics as m


def quat_z(theta: float) -> list[float]:
    return [math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2)]


def quat_x(theta: float) -> list[float]:
    return [math.cos(theta / 2), math.sin(theta / 2), 0.0, 0.0]


def test_path_length_is_sum_of_segment_norms() -> None:
    assert m.path_length([[0, 0, 0], [3, 4, 0], [3, 4, 12]]) == pytest.approx(17.0)
    assert m.path_length([[1, 2, 3]]) == 0.0


def test_rotation_length_zero_rotation() -> None:
    q = np.tile([1.0, 0, 0, 0], (20, 1))
    assert m.rotation_length(q) == pytest.approx(0.0, abs=1e-7)
    # q and -q are the same rotation
    assert m.rotation_length([[1.0, 0, 0, 0], [-1.0, 0, 0, 0]]) == pytest.approx(0.0, abs=1e-7)


def test_rotation_length_180_degrees_is_pi() -> None:
    assert m.rotation_length([quat_z(0.0), quat_z(math.pi)]) == pytest.approx(math.pi, abs=1e-12)
    assert m.rotation_length([[1.0, 0, 0, 0], [0, 1.0, 0, 0]]) == pytest.approx(math.pi, abs=1e-12)


def test_rotation_length_sums_steps() -> None:
    q = [quat_x(0.0), quat_x(math.pi / 2), quat_x(math.pi)]
    assert m.rotation_length(q) == pytest.approx(math.pi)


def test_quaternion_matrix_matches_mujoco() -> None:
    mujoco = pytest.importorskip("mujoco")
    q = np.array([0.3, -0.2, 0.9, 0.1])
    q /= np.linalg.norm(q)
    ref = np.zeros(9)
    mujoco.mju_quat2Mat(ref, q)
    np.testing.assert_allclose(m.quat_wxyz_to_matrix(q), ref.reshape(3, 3), atol=1e-12)


def test_completion_time_first_success_and_fallback() -> None:
    t = [10.0, 10.5, 11.0, 12.0]
    assert m.completion_time(t, [False, False, True, True], start_time=9.5) == (pytest.approx(1.5), True)
    assert m.completion_time(t, [False] * 4, start_time=9.5, end_time=13.0) == (pytest.approx(3.5), False)
    assert m.completion_time(t, None) == (pytest.approx(2.0), False)


def test_latency_over_distinct_commands() -> None:
    cs = np.array([0.0, 0.05, 0.1, 0.1, 0.15])  # step 3 re-applies step 2's command
    gr = cs + np.array([0.01, 0.02, 0.03, 0.03, 0.1])
    out = m.latency_stats(cs, gr)
    assert out["latency_mean_s"] == pytest.approx(0.04)
    assert out["latency_p50_s"] == pytest.approx(0.025)
    assert out["latency_p95_s"] == pytest.approx(0.03 + 0.85 * 0.07)
    assert math.isnan(m.latency_stats([], [])["latency_mean_s"])


# x: 0,1,1,3 at t: 0,1,3,4 → v = 1, 0, 2; Δt' = 1.5, 1.5 → a = -2/3, 4/3
T_IRR = [0.0, 1.0, 3.0, 4.0]
X_IRR = [[0.0, 0, 0], [1, 0, 0], [1, 0, 0], [3, 0, 0]]


def test_translational_jitter_irregular_timestamps_single_window() -> None:
    # T = 4 < L = 10: one window over everything, max |a| = 4/3
    assert m.translational_jitter(T_IRR, X_IRR) == pytest.approx(4 / 3)
    assert m.translational_jitter(T_IRR, X_IRR, window=4) == pytest.approx(4 / 3)


def test_translational_jitter_sliding_windows() -> None:
    # L = 3 → windows {a0}, {a1}: mean(2/3, 4/3) = 1
    assert m.translational_jitter(T_IRR, X_IRR, window=3) == pytest.approx(1.0)
    # uniform t, x = 0,0,0,0,1,3 → v = 0,0,0,1,2; a = 0,0,1,1; L = 4 → max over pairs: 0,1,1
    t = np.arange(6.0)
    x = np.array([0, 0, 0, 0, 1, 3.0])[:, None] * [1, 0, 0]
    assert m.translational_jitter(t, x, window=4) == pytest.approx(2 / 3)


def test_jitter_fewer_than_three_samples_is_nan() -> None:
    assert math.isnan(m.translational_jitter([0.0, 1.0], [[0, 0, 0], [1, 0, 0]]))
    assert math.isnan(m.rotational_jitter([0.0], [[1.0, 0, 0, 0]]))


def test_duplicate_timestamps_are_dropped_not_inf() -> None:
    t = [0.0, 1.0, 1.0, 3.0, 4.0]
    x = [[0.0, 0, 0], [1, 0, 0], [5, 0, 0], [1, 0, 0], [3, 0, 0]]
    v = m.translational_jitter(t, x)
    assert math.isfinite(v)
    assert v == pytest.approx(4 / 3)  # the second sample at t = 1 is dropped
    # all-equal times leave one distinct sample: NaN (unmeasured), not 0 and not inf
    assert math.isnan(m.translational_jitter([0.0, 0.0, 0.0], [[0, 0, 0], [1, 0, 0], [2, 0, 0]]))
    assert m.translational_jitter([0.0, 1, 2], [[0, 0, 0]] * 3) == 0.0


def test_rotational_jitter_irregular() -> None:
    # angle about z: 0, .1, .1, .3 at T_IRR → ω = .1, 0, .2 → α = -.2/3, .4/3
    q = [quat_z(a) for a in (0.0, 0.1, 0.1, 0.3)]
    assert m.rotational_jitter(T_IRR, q) == pytest.approx(0.4 / 3)
    assert m.rotational_jitter(np.arange(12.0), np.tile([1.0, 0, 0, 0], (12, 1))) == pytest.approx(0.0)


def test_rotational_jitter_through_180_degrees_is_finite() -> None:
    q = [quat_z(a) for a in np.linspace(0, 2 * math.pi, 9)]  # constant ω = π/4 rad/s, crosses π
    assert m.rotational_jitter(np.arange(9.0), q) == pytest.approx(0.0, abs=1e-6)


def test_loop_jitter_is_population_std_of_intervals() -> None:
    assert m.loop_jitter([0.0, 0.05, 0.15, 0.2]) == pytest.approx(0.05 * math.sqrt(2) / 3)
    assert m.loop_jitter([0.0, 0.05, 0.05, 0.15, 0.2], dedupe=True) == pytest.approx(0.05 * math.sqrt(2) / 3)
    assert math.isnan(m.loop_jitter([0.0, 1.0]))


def test_reset_rate() -> None:
    assert m.reset_rate(3, 12) == 0.25
    assert math.isnan(m.reset_rate(0, 0))


def test_episode_metrics_all_keys() -> None:
    out = m.episode_metrics(
        T_IRR, X_IRR, [quat_z(a) for a in (0.0, 0.1, 0.1, 0.3)],
        client_sent=[-0.1, 0.9, 2.9, 3.9], gateway_received=[-0.05, 0.95, 2.95, 3.95],
        success=[False, False, True, True], start_time=-1.0, end_time=4.5,
    )
    assert out["completion_time_s"] == pytest.approx(4.0)
    assert out["completed"] == 1.0
    assert out["duration_s"] == pytest.approx(5.5)
    assert out["path_length_m"] == pytest.approx(3.0)
    assert out["rotation_length_rad"] == pytest.approx(0.3)
    assert out["jitter_trans_mps2"] == pytest.approx(4 / 3)
    assert out["jitter_rot_radps2"] == pytest.approx(0.4 / 3)
    assert out["latency_mean_s"] == pytest.approx(0.05)
    assert out["server_loop_jitter_s"] == pytest.approx(np.std([1.0, 2.0, 1.0]))
    assert out["client_loop_jitter_s"] == pytest.approx(np.std([1.0, 2.0, 1.0]))
    assert all(isinstance(v, float) for v in out.values())
    bare = m.episode_metrics(T_IRR)
    assert math.isnan(bare["path_length_m"]) and math.isnan(bare["latency_p95_s"])


def test_jitter_uses_simulation_time_while_loop_jitter_keeps_wall_clock() -> None:
    # Uniform motion at 0.1 m per 50 ms of simulation time, applied at wandering wall-clock ticks.
    sim = np.arange(12) * 0.05
    wall = 1000.0 + sim + np.array([0, 0.02, -0.015, 0.01, 0.021, -0.02, 0, 0.012, -0.01, 0.02, 0, 0.01])
    pos = np.stack([np.arange(12) * 0.1, np.zeros(12), np.zeros(12)], axis=1)
    on_sim = m.episode_metrics(wall, pos, motion_t=sim)
    on_wall = m.episode_metrics(wall, pos)
    assert on_sim["jitter_trans_mps2"] == pytest.approx(0.0, abs=1e-9)  # constant velocity: no jitter
    assert on_wall["jitter_trans_mps2"] > 10.0  # the same motion differentiated on tick times
    assert on_sim["server_loop_jitter_s"] == on_wall["server_loop_jitter_s"] == pytest.approx(
        float(np.std(np.diff(wall))))


def test_compute_metrics_reads_xyzw_quaternions() -> None:
    from dataset.episode import Episode, compute_metrics

    n = 5
    angles = np.arange(n) * 0.1  # about z
    xyzw = np.stack([np.zeros(n), np.zeros(n), np.sin(angles / 2), np.cos(angles / 2)], axis=1)
    states = np.zeros((n, 3))
    states[:, 0] = np.arange(n) * 0.05
    ep = Episode(actions=np.zeros((n, 7)), states=states, obs={"q": xyzw, "p": np.zeros((n, 3))},
                 worker_applied=1000 + states[:, 0])
    got = compute_metrics(ep, pos_key="p", quat_key="q", quat_order="xyzw", sim_time=True)
    assert got["rotation_length_rad"] == pytest.approx(0.4)

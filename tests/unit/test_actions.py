"""Recorded actions: normalized, bounded, and decodable back to the applied target."""

import numpy as np

from worker import actions, quat


def test_round_trip_reproduces_the_target() -> None:
    rng = np.random.default_rng(1)
    prev_p, prev_q = np.array([0.1, 0.0, 1.0]), quat.normalize(np.array([0.0, 1.0, 0.1, 0.0]))
    for _ in range(50):
        dp = rng.uniform(-0.025, 0.025, 3)
        dq = quat.from_rotvec(rng.uniform(-0.05, 0.05, 3))
        p, q = prev_p + dp, quat.mul(dq, prev_q)
        a = actions.encode(prev_p, prev_q, p, q, 0.3, max_step=0.025, max_turn=0.1)
        assert a.shape == (actions.ACTION_DIM,) and np.all(np.abs(a) <= 1.0)
        p2, q2, g = actions.decode(prev_p, prev_q, a, max_step=0.025, max_turn=0.1)
        assert np.allclose(p2, p) and quat.angle_between(q2, q) < 1e-9 and abs(g - 0.3) < 1e-12
        prev_p, prev_q = p2, q2


def test_actions_are_clipped_and_gripper_maps_to_minus_one_one() -> None:
    p0, q0 = np.zeros(3), quat.IDENTITY
    a = actions.encode(p0, q0, np.array([1.0, -1.0, 0.0]), q0, 1.0, max_step=0.025, max_turn=0.1)
    assert list(a[:3]) == [1.0, -1.0, 0.0] and a[6] == 1.0
    assert actions.encode(p0, q0, p0, q0, 0.0, 0.025, 0.1)[6] == -1.0

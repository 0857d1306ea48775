"""Recorded actions: normalized, bounded, and decodable back to the applied target."""

import numpy as np
import pytest

from protocol import quat
from protocol.messages import Pose, SessionCommand, Twist
from worker import actions
from worker.actions import RAW_ACTION_DIM, raw_command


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


def _random_rows(n: int, seed: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    prev_p = rng.uniform(-0.5, 0.5, (n, 3))
    prev_q = quat.normalize_batch(rng.normal(size=(n, 4)))
    p = prev_p + rng.uniform(-0.04, 0.04, (n, 3))  # some beyond one tick: clipped
    q = quat.mul_batch(quat.from_rotvec_batch(rng.uniform(-0.15, 0.15, (n, 3))), prev_q)
    q[0] = prev_q[0]  # no rotation (the rotvec's small-angle branch)
    return prev_p, prev_q, p, q, rng.uniform(0, 1, n)


def test_encode_batch_equals_encode() -> None:
    prev_p, prev_q, p, q, g = _random_rows(64, 2)
    batch = actions.encode_batch(prev_p, prev_q, p, q, g, 0.025, 0.1)
    rows = np.array([actions.encode(*r, 0.025, 0.1) for r in zip(prev_p, prev_q, p, q, g, strict=True)])
    assert batch.shape == (64, actions.ACTION_DIM)
    assert np.allclose(batch, rows, rtol=0, atol=1e-12)


def test_decode_batch_is_bit_identical_to_decode() -> None:
    """Live control decodes all slots at once, the replay one row at a time: same bits."""
    prev_p, prev_q, p, q, g = _random_rows(64, 3)
    a = actions.encode_batch(prev_p, prev_q, p, q, g, 0.025, 0.1)
    pos, qq, grip = actions.decode_batch(prev_p, prev_q, a, 0.025, 0.1)
    for i in range(64):
        p1, q1, g1 = actions.decode(prev_p[i], prev_q[i], a[i], 0.025, 0.1)
        assert np.array_equal(p1, pos[i]) and np.array_equal(q1, qq[i]) and g1 == grip[i]
    # and it is the documented formula (an independent per-row computation)
    for i in range(64):
        ref_q = quat.normalize(quat.mul(quat.from_rotvec(a[i, 3:6] * 0.1), prev_q[i]))
        assert np.allclose(qq[i], ref_q, rtol=0, atol=1e-12)
        assert np.allclose(pos[i], prev_p[i] + a[i, :3] * 0.025, rtol=0, atol=0)


def test_raw_command_row_follows_the_documented_layout() -> None:
    """pose p(3) q(4) engaged(1), twist v(3) w(3), gripper_closed(1), mode(1); NaN where absent."""
    pose = SessionCommand(
        seq=1,
        t_sent=0.0,
        t_recv=0.0,
        mode="pose",
        engaged=True,
        gripper_closed=True,
        pose=Pose(p=[0.1, 0.2, 0.3], q=[1.0, 0.0, 0.0, 0.0]),
    )
    np.testing.assert_array_equal(raw_command(pose), [0.1, 0.2, 0.3, 1, 0, 0, 0, 1, *[np.nan] * 6, 1, 0])
    twist = SessionCommand(
        seq=2, t_sent=0.0, t_recv=0.0, mode="twist", twist=Twist(v=[0.01, 0, 0], w=[0, 0, 0.5])
    )
    np.testing.assert_array_equal(raw_command(twist), [*[np.nan] * 7, 0, 0.01, 0, 0, 0, 0, 0.5, 0, 1])
    assert np.isnan(raw_command(None)).all() and raw_command(None).shape == (RAW_ACTION_DIM,)
    bad = SessionCommand(
        seq=3, t_sent=0.0, t_recv=0.0, mode="pose", pose=Pose(p=[0.1, 0.2], q=[1.0, 0, 0, 0])
    )
    with pytest.raises(ValueError, match="raw command of 15 values"):
        raw_command(bad)

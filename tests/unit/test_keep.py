"""What counts as a demo (dataset/keep.py): the operator's choice first, idle episodes never."""

from __future__ import annotations

import numpy as np
import pytest

from dataset.keep import commanded_motion, keep_episode, step_moves

OPEN, CLOSED = -1.0, 1.0


def action(dp: float = 0.0, gripper: float = OPEN) -> np.ndarray:
    return np.array([dp, 0, 0, 0, 0, 0, gripper])


@pytest.mark.parametrize("moved", [True, False])
def test_discard_never_and_end_always(moved: bool) -> None:
    assert not keep_episode("discard", moved)
    assert keep_episode("end", moved)


@pytest.mark.parametrize("reason", ["reset", "leave", "preempted", "worker_reaped", "shutdown"])
def test_other_reasons_keep_only_episodes_with_motion(reason: str) -> None:
    assert keep_episode(reason, True) and not keep_episode(reason, False)


def test_motion_is_a_pose_delta_or_a_gripper_change() -> None:
    assert not commanded_motion(np.stack([action()] * 5))
    assert not commanded_motion(np.zeros((0, 7)))
    assert commanded_motion(np.stack([action(), action(0.2)]))
    assert commanded_motion(np.stack([action(), action(gripper=CLOSED)]))
    # a gripper left closed by the previous episode is no motion of this one
    assert not commanded_motion(np.stack([action(gripper=CLOSED)] * 3))
    assert not step_moves(action(1e-9), OPEN)  # numerical noise
    assert step_moves(action(gripper=OPEN), CLOSED)

"""The worker's recorder applies dataset/keep.py: discarded and idle episodes leave no demo and no
journal behind (so no later sweep resurrects them); moved ones become demos with their end reason."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from worker.actions import RAW_ACTION_DIM
from worker.recorder import Recorder

MODEL = "<mujoco/>"


def drive(rec: Recorder, slot: int, actions: list[np.ndarray]) -> None:
    for k, a in enumerate(actions):
        rec.record(
            slot,
            action=a,
            raw=np.zeros(RAW_ACTION_DIM),
            state=np.zeros(4),
            obs={"robot0_eef_pos": np.array([0.01 * k, 0, 0]), "robot0_eef_quat": np.array([1.0, 0, 0, 0])},
            success=False,
            times=(k * 0.05, k * 0.05, k * 0.05),
        )


IDLE = np.array([0, 0, 0, 0, 0, 0, -1.0])
MOVE = np.array([0.5, 0, 0, 0, 0, 0, -1.0])
CLOSE = np.array([0, 0, 0, 0, 0, 0, 1.0])  # the gripper command alone


@pytest.mark.parametrize(
    ("reason", "actions", "kept"),
    [
        ("discard", [MOVE] * 5, False),
        ("reset", [IDLE] * 5, False),
        ("leave", [IDLE] * 5, False),
        ("reset", [IDLE, IDLE, MOVE, IDLE], True),
        ("leave", [IDLE, IDLE, CLOSE], True),
        ("leave", [CLOSE, CLOSE, CLOSE], False),  # closed since the last episode: no new command
        ("end", [IDLE] * 5, True),
    ],
)
def test_what_the_recorder_keeps(tmp_path: Path, reason: str, actions: list[np.ndarray], kept: bool) -> None:
    summaries: list[dict[str, Any]] = []
    rec = Recorder(
        tmp_path, "lift", "local", "t", MODEL, {}, 1, on_episode=lambda s, e, d: summaries.append(d)
    )
    rec.start(0, "sess", "ada", "gamepad", 0)
    drive(rec, 0, actions)
    future = rec.finish(0, reason, "1" if reason == "end" else "")
    assert future is not None
    name = future.result(timeout=30)
    rec.close()
    assert not list((tmp_path / "journal").glob("*.journal"))  # nothing left for a sweep to turn into a demo
    (summary,) = summaries
    assert (summary["kept"], summary["reason"]) == (kept, reason)
    if not kept:
        assert name is None and summary["demo"] is None
        if rec.path.exists():
            with h5py.File(rec.path, "r") as f:
                assert not list(f.get("data", {}))
        return
    with h5py.File(rec.path, "r") as f:
        g = f["data"][summary["demo"]]
        assert (g.attrs["end_reason"], g.attrs["operator"], g.attrs["device"]) == (reason, "ada", "gamepad")


@pytest.mark.parametrize("moved", [False, True])
def test_a_caller_with_absolute_actions_says_whether_the_operator_moved(tmp_path: Path, moved: bool) -> None:
    """The robot station records absolute targets (every row looks like motion to step_moves): its
    `moved` decides, so an idle episode ended by reset is still no demo."""
    summaries: list[dict[str, Any]] = []
    rec = Recorder(
        tmp_path, "franka", "local", "t", MODEL, {}, 1, on_episode=lambda s, e, d: summaries.append(d)
    )
    rec.start(0, "sess", "ada", "phone", 0)
    target = np.array([0.5, 0.0, 0.4, 1.0, 0.0, 0.0, 0.0, 0.0])  # pos, quat, gripper
    for k in range(5):
        rec.record(
            0,
            action=target,
            raw=np.zeros(RAW_ACTION_DIM),
            state=np.zeros(4),
            obs={"robot0_eef_pos": target[:3], "robot0_eef_quat": target[3:7]},
            success=False,
            times=(k * 0.05, k * 0.05, k * 0.05),
            moved=moved and k >= 3,
        )
    future = rec.finish(0, "reset", "")
    assert future is not None
    future.result(timeout=30)
    rec.close()
    (summary,) = summaries
    assert summary["kept"] is moved

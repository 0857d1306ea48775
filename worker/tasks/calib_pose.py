"""Calibration task `calib_pose` (pose targets): see worker/tasks/curriculum.py."""

from __future__ import annotations

from worker.tasks.curriculum import CALIBRATION_DWELL_S, marker_task

TASK = marker_task(
    "calib_pose",
    "pose",
    4,
    "Calibration: match each target's position and orientation (stick: gripper axis, tab: fingers).",
    dwell_s=CALIBRATION_DWELL_S,
)

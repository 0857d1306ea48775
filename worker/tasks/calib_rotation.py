"""Calibration task `calib_rotation` (rotation targets): see worker/tasks/curriculum.py."""

from __future__ import annotations

from worker.tasks.curriculum import marker_task

TASK = marker_task(
    "calib_rotation",
    "rotation",
    5,
    "Calibration: point the beam out of the gripper through each target circle in turn.",
)

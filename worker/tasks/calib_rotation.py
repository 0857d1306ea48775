"""Calibration task `calib_rotation` (rotation targets): see worker/tasks/curriculum.py."""

from __future__ import annotations

from worker.tasks.curriculum import CALIBRATION_DWELL_S, marker_task

TASK = marker_task(
    "calib_rotation",
    "rotation",
    5,
    "Calibration: point the beam out of the gripper through each target circle in turn.",
    dwell_s=CALIBRATION_DWELL_S,
)

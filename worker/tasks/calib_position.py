"""Calibration task `calib_position` (position targets): see worker/tasks/curriculum.py."""

from __future__ import annotations

from worker.tasks.curriculum import CALIBRATION_DWELL_S, marker_task

TASK = marker_task(
    "calib_position",
    "position",
    5,
    "Calibration: move the gripper to each glowing target sphere in turn.",
    dwell_s=CALIBRATION_DWELL_S,
)

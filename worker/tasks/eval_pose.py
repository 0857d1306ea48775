"""Evaluation task `eval_pose` (pose targets): see worker/tasks/curriculum.py."""

from __future__ import annotations

from worker.tasks.curriculum import marker_task

TASK = marker_task(
    "eval_pose",
    "pose",
    4,
    "Evaluation: match 4 target poses (6-DoF) within 40 s; scored.",
    time_limit_s=40.0,
)

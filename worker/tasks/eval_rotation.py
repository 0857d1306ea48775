"""Evaluation task `eval_rotation` (rotation targets): see worker/tasks/curriculum.py."""

from __future__ import annotations

from worker.tasks.curriculum import marker_task

TASK = marker_task(
    "eval_rotation",
    "rotation",
    5,
    "Evaluation: point the beam through 5 circles within 30 s; scored.",
    time_limit_s=30.0,
)

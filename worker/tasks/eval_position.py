"""Evaluation task `eval_position` (position targets): see worker/tasks/curriculum.py."""

from __future__ import annotations

from worker.tasks.curriculum import marker_task

TASK = marker_task(
    "eval_position",
    "position",
    5,
    "Evaluation: reach 5 targets within 30 s; scored on completion, time and accuracy.",
    time_limit_s=30.0,
)

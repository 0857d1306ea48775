"""Evaluation task `eval_trace` (beam-path tracing): see worker/tasks/curriculum.py."""

from __future__ import annotations

from worker.tasks.curriculum import marker_task

TASK = marker_task(
    "eval_trace",
    "trace",
    8,
    "Evaluation: trace the path of 8 circles with the beam within 30 s; scored, also by its deviation.",
    time_limit_s=30.0,
)

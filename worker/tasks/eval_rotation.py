"""Evaluation task `eval_rotation` (rotation targets): see worker/tasks/curriculum.py."""

from __future__ import annotations

from worker.tasks.curriculum import marker_task

HIDE_AFTER_S = 3.0  # s a circle stays visible once it is the current target

TASK = marker_task(
    "eval_rotation",
    "rotation",
    5,
    "Evaluation: point the beam through 5 circles within 30 s; each circle disappears 3 s after it "
    "becomes the current one (remember where it was); scored.",
    time_limit_s=30.0,
    hide_after_s=HIDE_AFTER_S,
)

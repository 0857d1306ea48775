"""Which ended episodes become demos: what the operator chose, and never an idle episode.

A newcomer's first file was mostly junk: episodes ended by `reset` or `leave` before the arm ever
moved, which have a path length of about 0 and then win every "shortest path" filter. The rule
(docs/metrics.md, "What counts as a demo"):

- `discard`: never kept: the operator threw it away.
- `end` (with or without a success verdict): always kept: the operator chose to finish it.
- every other reason (`reset`, `leave`, `preempted`, `worker_reaped`, `shutdown`, ...): kept only
  if the operator commanded motion, i.e. some recorded action moved the target pose or changed
  the gripper command. The demo records its reason in the `end_reason` attribute, so `end_reason==reset` demos
  can still be filtered out or studied.

Pure functions of the recorded actions (`worker/actions.py` layout: 6 normalized pose deltas, then
the gripper command in [-1 open, 1 closed]).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

ALWAYS_KEPT = frozenset({"end"})
NEVER_KEPT = frozenset({"discard"})
MOTION_EPS = 1e-6  # a normalized delta below this is numerical noise, not a command
ARM_ACTION_DIM = 7  # one arm's part of the action (multi-arm actions concatenate them)


def step_moves(action: ArrayLike, gripper0: float | ArrayLike) -> bool:
    """True when this one action moves the target pose or changes the gripper from `gripper0`, the
    gripper command the episode started with (a gripper left closed by the last episode is no motion).

    A multi-arm action (7 per arm, robot0 first) moves when any arm's part does; `gripper0` is then
    every arm's first gripper command."""
    a = np.asarray(action, dtype=float)
    if a.size > ARM_ACTION_DIM and a.size % ARM_ACTION_DIM == 0:
        arms = a.size // ARM_ACTION_DIM
        g0 = np.broadcast_to(np.asarray(gripper0, dtype=float), (arms,))
        return any(
            step_moves(a[ARM_ACTION_DIM * i : ARM_ACTION_DIM * (i + 1)], float(g0[i])) for i in range(arms)
        )
    return bool(
        np.any(np.abs(a[:6]) > MOTION_EPS) or (len(a) > 6 and abs(a[6] - float(gripper0)) > MOTION_EPS)
    )


def commanded_motion(actions: ArrayLike) -> bool:
    """True when any of an episode's actions (rows, in order) moved the target or the gripper."""
    a = np.atleast_2d(np.asarray(actions, dtype=float))
    if a.size == 0:
        return False
    if a.shape[1] > ARM_ACTION_DIM and a.shape[1] % ARM_ACTION_DIM == 0:
        gripper0: float | np.ndarray = a[0, 6::ARM_ACTION_DIM].copy()
    else:
        gripper0 = float(a[0, 6]) if a.shape[1] > 6 else 0.0
    return any(step_moves(row, gripper0) for row in a)


def keep_episode(reason: str, moved: bool) -> bool:
    """Whether an episode that ended for `reason` becomes a demo."""
    if reason in NEVER_KEPT:
        return False
    if reason in ALWAYS_KEPT:
        return True
    return moved

"""What the two-arm tasks share: the arms, their workspaces and per-arm grasp checks.

Two Pandas side by side (`scene.two_panda_spec`): robot0 = `right` at y = -0.3, robot1 = `left` at
y = +0.3, robosuite's order. Each arm's TCP box covers its own half of the table and 12 cm past the
middle, so the two can meet there (a handover, a pot between them) but neither reaches the other's
far side: the per-arm clamp keeps the arms from sweeping through each other's base.
"""

from __future__ import annotations

from typing import Any

import mujoco

from worker import scene
from worker.tasks.common import grasped

ARMS = ("right", "left")
_X = (-0.25, 0.35)
_Z = (scene.TABLE_TOP_Z + 0.03, scene.TABLE_TOP_Z + 0.55)
OVERLAP = 0.12  # m past the middle (y = 0) each arm may reach
WORKSPACES = (
    ((_X[0], -0.55, _Z[0]), (_X[1], OVERLAP, _Z[1])),  # right
    ((_X[0], -OVERLAP, _Z[0]), (_X[1], 0.55, _Z[1])),  # left
)

# The TaskSpec fields every two-arm task shares (`TaskSpec(..., **TWO_ARM)`): the arms, each one's
# workspace (workspace_min/max, the right arm's, is what tasks.json shows as the task's), both wrists.
TWO_ARM: dict[str, Any] = {
    "arms": ARMS,
    "workspace_min": WORKSPACES[0][0],
    "workspace_max": WORKSPACES[0][1],
    "arm_workspaces": WORKSPACES,
    "cameras": ("front", "wrist", "robot1_wrist"),
}


def held_by(model: mujoco.MjModel, data: mujoco.MjData, geom: str | tuple[str, ...], arm: int) -> bool:
    """Arm `arm`'s (index in ARMS) finger pads are both on `geom`."""
    return grasped(model, data, geom, prefix=scene.arm_prefix(arm))

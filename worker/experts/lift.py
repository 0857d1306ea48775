"""Lift expert: above the cube, down, close, lift."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from protocol import quat as quatlib
from worker import scene
from worker.experts.base import ExpertParams, Observation, Phase, ScriptedExpert, yaw_quat

FLOOR = scene.TABLE_TOP_Z + 0.03  # the workspace floor of the TCP


def grasp_pose(
    obs: Observation, name: str, dz: float = 0.0, square: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """TCP at the object's centre (raised by dz, never below the floor), fingers across its faces."""
    p = obs.pos(name).copy()
    p[2] = max(p[2] + dz, FLOOR)
    yaw = obs.yaw(name)
    return p, yaw_quat(quatlib.square_yaw(yaw) if square else yaw)


class LiftExpert(ScriptedExpert):
    def __init__(self, params: ExpertParams | None = None, **kw: float) -> None:
        super().__init__(params or ExpertParams(**kw))  # type: ignore[arg-type]

    def phases(self) -> Sequence[Phase]:
        def above(o: Observation) -> tuple[np.ndarray, np.ndarray]:
            return grasp_pose(o, "cube", dz=0.10)

        def at(o: Observation) -> tuple[np.ndarray, np.ndarray]:
            return grasp_pose(o, "cube", dz=0.015)

        def up(o: Observation) -> tuple[np.ndarray, np.ndarray]:
            return o.ee_pos + np.array([0.0, 0.0, 0.12]), o.ee_quat

        return (
            Phase("above cube", above, closed=False, tol=0.015),
            Phase("descend", at, closed=False, tol=0.008),
            Phase("grasp", lambda o: (o.ee_pos, o.ee_quat), closed=True, tol=1.0, settle=8),
            Phase("lift", up, closed=True, tol=0.02, until=lambda o: o.success, settle=4),
        )

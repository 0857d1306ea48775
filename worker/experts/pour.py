"""Pour expert: grasp the mug from above across x, carry it over the bin, tilt it about x, wait."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from protocol import quat as quatlib
from worker.experts.base import ExpertParams, Observation, Phase, ScriptedExpert, yaw_quat
from worker.experts.drawers import hold, pick

TILT = 2.0  # rad about world x: the opening turns to -y, away from the fingers (they clamp at +-x)


class PourExpert(ScriptedExpert):
    def __init__(self, params: ExpertParams | None = None, **kw: float) -> None:
        super().__init__(params or ExpertParams(**kw))  # type: ignore[arg-type]

    def phases(self) -> Sequence[Phase]:
        from worker.tasks import pour as p

        carry = p.scene.TABLE_TOP_Z + 0.2
        across = yaw_quat(np.pi / 2)  # fingers clamp the mug at +-x
        tilted = quatlib.mul(np.array([np.cos(TILT / 2), np.sin(TILT / 2), 0.0, 0.0]), across)

        def over_bin(o: Observation) -> tuple[np.ndarray, np.ndarray]:
            return np.array([p.BIN[0], p.BIN[1] + 0.04, carry]), across

        def tilt(o: Observation) -> tuple[np.ndarray, np.ndarray]:
            return np.array([p.BIN[0], p.BIN[1] + 0.04, carry]), tilted

        return [
            *pick("mug", dz=p.MUG_H - 0.016, lift_to=carry, yaw=lambda o: np.pi / 2),
            Phase("over the bin", over_bin, closed=True, tol=0.012, settle=3),
            Phase("pour", tilt, closed=True, tol=0.03, settle=15, max_ticks=120),
            Phase("upright again", over_bin, closed=True, tol=0.03, settle=2, max_ticks=80),
        ]


class NoTiltPourExpert(PourExpert):
    """The negative case: carries the mug over the bin and back, never tilting it."""

    def phases(self) -> Sequence[Phase]:
        ps = list(super().phases())
        return [*ps[:-2], Phase("wait", hold, closed=True, tol=1.0, settle=20)]
